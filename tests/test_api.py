"""The Python API: `import taoreg`, the README's example as it stands, the mesh route, and a
library call that writes nothing until asked."""
import json
import os
import re
import subprocess
import sys

import numpy as np
import pytest

import taoreg
from taoreg.output import sha256
from taoreg.parallel import world
from taoreg.phantom.case import make_phantom
from tests.helpers.cli import ROOT, env


def readme_example():
    """The first python block of the README's "Python API" section."""
    readme = open(os.path.join(ROOT, "README.md")).read()
    section = readme[readme.index("## Python API"):]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def listing(folder):
    return sorted(os.path.relpath(os.path.join(r, f), folder) for r, _, fs in os.walk(folder) for f in fs)


def test_import_taoreg_does_not_start_petsc():
    # the command line gives PETSc its options before anything initializes it
    code = "import sys, taoreg; print(taoreg.__version__, 'petsc4py.PETSc' in sys.modules, sorted(taoreg.__all__)[:2])"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, env=env())
    assert r.returncode == 0, r.stderr
    assert r.stdout.split()[:2] == [taoreg.__version__, "False"]
    assert "register" in taoreg.__all__ and set(taoreg.__all__) <= set(dir(taoreg))


def test_readme_example_runs_as_it_stands(tmp_path, monkeypatch):
    make_phantom(world(), str(tmp_path / "out" / "phantom"), scale=0.6, spacing=(1.5, 1.5, 2.0), h=3.5,
                 n_landmarks=2, log=lambda s: None)
    monkeypatch.chdir(tmp_path)
    before = listing(tmp_path)
    namespace = {}
    exec(compile(readme_example(), "README.md", "exec"), namespace)
    result = namespace["result"]
    assert isinstance(result, taoreg.ImageRegistration)
    assert sorted(result.E) == [1, 2, 3, 4, 5] and result.estimated == (2, 3, 4)
    assert all(e > 0 for e in result.E.values())
    assert result.summary["organs"]["3"]["dice_after"] > result.summary["organs"]["3"]["dice_before"]
    written = sorted(set(listing(tmp_path)) - set(before))
    # only write() wrote, and it wrote what the command line writes
    assert all(w.startswith("out/api/") for w in written), written
    assert {"out/api/displacement.nii.gz", "out/api/result.h5", "out/api/summary.json",
            "out/api/report.png"} <= set(written)


def test_mesh_route_returns_a_registration_and_writes_nothing(tmp_path, monkeypatch):
    from tests.helpers.meshes import ball_surface, cube_with_organ

    monkeypatch.chdir(tmp_path)
    mesh, ball = cube_with_organ(), ball_surface((6.3, 5.8, 6.1), 2.9)
    lines = []
    # nodal loads: the organ is a cube and its reference a ball, which no smooth pressure makes
    result = taoreg.register(mesh, {2: ball}, loads="nodal", fix_outer_boundary=True, distance_spacing=0.5,
                             alternate_cycles=3, log=lines.append)
    assert os.listdir(tmp_path) == []
    assert isinstance(result, taoreg.Registration) and result.estimated == (2,)
    assert result.displacement.shape == mesh.points.shape and np.abs(result.displacement).max() > 0.1
    assert result.summary["surface_rms_mm"]["2"] < result.summary["surface_rms_before_mm"]["2"] / 5
    # the stop reason names the library's parameter (the command line would name its option),
    # marked in the progress lines for a caller to show as it likes
    stop = result.summary["stop_reason"]
    assert any(p in stop for p in ("rms_tol", "alternate_rtol", "alternate_cycles")) and "-taoreg" not in stop
    assert any(" it " in l for l in lines) and not any("-taoreg" in l for l in lines)
    assert any(l.startswith("taoreg: stopped:") and "`" in l for l in lines)
    result.write("out")
    assert sorted(os.listdir(tmp_path / "out")) == [".taoreg.lock", "result.h5", "result.xdmf", "summary.json"]
    # the summary, renamed last, names the set it belongs to
    files = json.loads((tmp_path / "out" / "summary.json").read_text())["files"]
    assert files == {n: sha256(str(tmp_path / "out" / n)) for n in ("result.h5", "result.xdmf")}


def test_settings_by_name_and_their_errors():
    s = taoreg.RegistrationSettings().replace(fixed_labels=(5,), alternate_cycles=7, energy_penalty=0.1)
    assert s.model.fixed_labels == (5,) and s.optimizer.alternate_cycles == 7 and s.energy_penalty == 0.1
    assert taoreg.RegistrationSettings().replace() == taoreg.RegistrationSettings()
    with pytest.raises(TypeError, match="no setting 'alternate_cycle'"):
        taoreg.RegistrationSettings().replace(alternate_cycle=7)
    with pytest.raises(taoreg.InputError, match="^alternate_its and alternate_cycles must be at least 1$") as e:
        taoreg.OptimizerSettings(alternate_cycles=0)
    assert e.value.marked == "`alternate_its` and `alternate_cycles` must be at least 1"
    with pytest.raises(taoreg.InputError, match="size_mm must be a positive number"):
        taoreg.MeshingSettings(size_mm=-1)
