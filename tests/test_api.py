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
from taoreg.errors import plain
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
    # no lock left behind, and the log of the run (issue 32)
    assert sorted(os.listdir(tmp_path / "out")) == ["result.h5", "result.xdmf", "summary.json", "taoreg.log"]
    log = (tmp_path / "out" / "taoreg.log").read_text()
    assert log.startswith(f"# taoreg {taoreg.__version__}, written by the Python API") \
        and log.endswith("".join(plain(line) + "\n" for line in lines))  # the log's lines, marks removed
    # the summary, renamed last, names the set it belongs to
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["files"] == {n: sha256(str(tmp_path / "out" / n)) for n in ("result.h5", "result.xdmf", "taoreg.log")}
    assert summary["provenance"]["taoreg_version"] == taoreg.__version__


def test_register_gives_register_images_one_inputs_object(monkeypatch):
    """register(moving, reference, ...) takes the fields of RegistrationInputs by name and
    hands register_images one RegistrationInputs, the settings, and its own keywords; nothing
    is read here (the files do not exist)."""
    import taoreg.imaging.pipeline as pipeline

    calls = []
    monkeypatch.setattr(pipeline, "register_images", lambda *a, **k: calls.append((a, k)) or "result")
    log = lambda text: None  # noqa: E731
    assert taoreg.register("m.nii.gz", "r.nii.gz", fixed_labels=(5,), moving_image="i.nii.gz", landmarks="p.csv",
                           outside_mesh="identity", size_mm=3.0, log=log) == "result"
    (inputs, settings), changes = calls[0]
    assert inputs == taoreg.RegistrationInputs("m.nii.gz", "r.nii.gz", moving_image="i.nii.gz", landmarks="p.csv",
                                               outside_mesh="identity")
    assert settings.model.fixed_labels == (5,) and changes == dict(size_mm=3.0, log=log)


def test_register_images_takes_a_registration_inputs():
    with pytest.raises(taoreg.InputError) as e:
        taoreg.register_images("moving.nii.gz", "reference.nii.gz")
    assert e.value.marked.startswith("`inputs` must be a RegistrationInputs (got str)") and e.value.collective
    with pytest.raises(taoreg.InputError, match="^outside_mesh must be one of extend, identity, not 'zero'$"):
        taoreg.register("moving.nii.gz", "reference.nii.gz", outside_mesh="zero")


def test_settings_by_name_and_their_errors():
    s = taoreg.RegistrationSettings().replace(fixed_labels=(5,), alternate_cycles=7, energy_penalty=0.1)
    assert s.model.fixed_labels == (5,) and s.optimizer.alternate_cycles == 7 and s.energy_penalty == 0.1
    assert taoreg.RegistrationSettings().replace() == taoreg.RegistrationSettings()
    with pytest.raises(TypeError, match="no setting 'alternate_cycle'"):
        taoreg.RegistrationSettings().replace(alternate_cycle=7)
    with pytest.raises(taoreg.InputError, match="^alternate_cycles must be a whole number of at least 1 \\(got 0\\)$") as e:
        taoreg.OptimizerSettings(alternate_cycles=0)
    assert e.value.marked == "`alternate_cycles` must be a whole number of at least 1 (got 0)"
    with pytest.raises(taoreg.InputError, match="size_mm must be a positive number"):
        taoreg.MeshingSettings(size_mm=-1)


@pytest.mark.parametrize("changes, message", [
    # ranges of every numeric setting, at construction
    (dict(rms_tol=-1), "`rms_tol` must be a non-negative number (got -1)"),
    (dict(alternate_rtol=-0.1), "`alternate_rtol` must be a non-negative number"),
    (dict(alternate_its=0), "`alternate_its` must be a whole number of at least 1"),
    (dict(alternate_cycles=2.5), "`alternate_cycles` must be a whole number of at least 1 (got 2.5)"),
    (dict(lag_max_its=0), "`lag_max_its` must be a whole number of at least 1"),
    (dict(step_bound=-1), "`step_bound` must be a non-negative number"),
    (dict(factor_memory_share=0), "`factor_memory_share` must be in (0, 1] (got 0)"),
    (dict(direct_max_tets=-1), "`direct_max_tets` must be a non-negative whole number"),
    (dict(distance_spacing=0), "`distance_spacing` must be a positive number"),
    (dict(image_window=float("inf")), "`image_window` must be a positive number (got inf)"),
    (dict(init_smoothing=-1), "`init_smoothing` must be a non-negative whole number"),
    (dict(contour_uncertainty=float("nan")), "`contour_uncertainty` must be a non-negative number (got nan)"),
    (dict(poisson_max=0.5), "`poisson_max` must be in [0, 0.5) (got 0.5)"),
    (dict(poisson_min=0.3, poisson_max=0.2), "`poisson_min` and `poisson_max` must satisfy 0 <= min < max < 0.5"),
    # E and nu: positive, finite, E_min <= E0 <= E_max, nu in (-1, 0.5), before any mesh
    (dict(E0=-1), "`E0`: -1 (the default) is out of range (0 < value)"),
    (dict(E0={None: 10.0, 3: 0.0}), "`E0`: 0 for label 3 is out of range (0 < value)"),
    (dict(E0={None: 10.0, 3: float("inf")}), "`E0`: the value of label 3 must be a finite number (got inf)"),
    (dict(E_min={None: -1.0}), "`E_min`: -1 (the default) is out of range"),
    (dict(poisson=0.7), "`poisson`: 0.7 (the default) is out of range (-1 < value < 0.5)"),
    (dict(poisson={None: 0.3, 2: -1.0}), "`poisson`: -1 for label 2 is out of range"),
    (dict(E_min=20.0), "`E0` 10 (the default) is outside its bounds [`E_min` 20, `E_max` 10000]"),
    (dict(E_max={3: 5.0}), "`E0` 10 of label 3 is outside its bounds [`E_min` 0.1, `E_max` 5]"),
    (dict(E_min={3: 20.0}, E_max={3: 10.0}, E0={None: 10.0, 3: 15.0}), "`E_min` 20 is above `E_max` 10 for label 3"),
    (dict(estimate_labels=(2,), E0={None: 10.0, 2: 1e5}), "`E0` 100000 of label 2 is outside its bounds"),
    # types, named
    (dict(E0="abc"), "`E0` must be a number or {label: number}"),
    (dict(E0={"2": 30.0}), "`E0`: '2' is not a label"),
    (dict(label_names=["prostate"]), "`label_names` must be {label: name} (got ['prostate'])"),
    (dict(label_names={2: 7}), "`label_names`: the name of label 2 must be text (got 7)"),
    (dict(fixed_labels="5"), "`fixed_labels` must be a label or a list of labels (got '5')"),
    (dict(organs=(2, 2.5)), "`organs`: 2.5 is not a label"),
    (dict(force_labels=(2**40,)), "`force_labels`: 1099511627776 is not a label (an integer from 0 to 2147483647)"),
    (dict(tissue_label="1"), "`tissue_label`: '1' is not a label"),
    (dict(fix_outer_boundary="yes"), "`fix_outer_boundary` must be True or False (got 'yes')"),
    (dict(alternate=1), "`alternate` must be True or False (got 1)"),
    (dict(rms_tol="0.1"), "`rms_tol` must be a non-negative number (got '0.1')"),
    (dict(pressure_modes=True), "`pressure_modes` must be a whole number of at least 1 (got True)"),
    (dict(model={"E0": 5.0}), "`model` must be a ModelSettings (got dict)"),
])
def test_every_setting_is_checked_when_made(changes, message):
    with pytest.raises(taoreg.InputError) as e:
        taoreg.RegistrationSettings().replace(**changes)
    assert e.value.marked == message or e.value.marked.startswith(message), e.value.marked
    assert e.value.collective


def test_settings_are_normalized():
    s = taoreg.RegistrationSettings().replace(E0=12, fixed_labels=np.int64(5), E_max={None: 1e3, np.int32(2): 50},
                                              label_names={np.int64(2): "prostate"}, estimate_labels=[2])
    assert s.model.E0 == {None: 12.0} and s.model.fixed_labels == (5,) and s.E_max == {None: 1000.0, 2: 50.0}
    assert s.label_names == {2: "prostate"} and s.estimate_labels == (2,)
    assert all(type(k) is int for k in s.E_max if k is not None) and type(s.model.E0[None]) is float
    # a fixed region stiffer than the bounds of the estimated ones is no error
    taoreg.RegistrationSettings().replace(E0={None: 10.0, 5: 1e6}, fixed_labels=(5,))


@pytest.mark.parametrize("changes, message", [
    (dict(E0=-1), "E0: -1 (the default) is out of range"),
    (dict(E0="abc"), "E0 must be a number or {label: number}"),
    (dict(label_names=["prostate"]), "label_names must be {label: name}"),
    (dict(settings={"E0": 1.0}), "settings must be a RegistrationSettings (got dict)"),
])
@pytest.mark.parametrize("route", ["images", "mesh"])
def test_register_checks_its_settings_before_reading_anything(tmp_path, route, changes, message):
    """InputError naming the parameter, before any input is read (the files do not exist)."""
    moving, reference = (("moving.nii.gz", "reference.nii.gz") if route == "images" else ("moving.msh", {2: "a.stl"}))
    with pytest.raises(taoreg.InputError, match="^" + re.escape(message)):
        taoreg.register(str(tmp_path / moving), reference, **changes)


def test_labels_beyond_32_bits_name_the_file(tmp_path):
    import SimpleITK as sitk

    a = np.ones((12, 12, 12), np.int64)
    a[4:8, 4:8, 4:8] = 2**40
    path = str(tmp_path / "moving.nrrd")
    sitk.WriteImage(sitk.GetImageFromArray(a), path)
    with pytest.raises(taoreg.InputError, match=f"^moving labels image {re.escape(path)} holds label 1099511627776: "
                                                f"labels must be 32-bit integers$"):
        taoreg.register(path, path, fix_outer_boundary=True)
    with pytest.raises(taoreg.InputError, match=r"^box\.vtu: region id 1099511627776 is beyond 32-bit integers$"):
        taoreg.make_mesh(np.eye(4, 3), [[0, 1, 2, 3]], np.array([2**40]), source="box.vtu")


def test_per_label_settings_must_name_regions_of_the_mesh():
    """A labelmap or label list naming a label that is no region of the mesh would be ignored
    (E0 of region 9 in a mesh of regions 1 and 2): refused, naming the parameter, the label
    and the regions there are."""
    from tests.helpers.meshes import cube_with_organ

    mesh = cube_with_organ()
    s = taoreg.RegistrationSettings()
    s.check_regions(mesh.labels, mesh.source)
    for changes, what in ((dict(E0={None: 10.0, 9: 30.0}), "E0"), (dict(poisson={None: 0.4, 9: 0.3}), "poisson"),
                          (dict(E_min={9: 1.0}), "E_min"), (dict(E_max={9: 100.0}), "E_max"),
                          (dict(fixed_labels=(9,)), "fixed_labels"), (dict(estimate_labels=(9,)), "estimate_labels"),
                          (dict(force_labels=(2, 9)), "force_labels"), (dict(estimate_poisson=(9,)), "estimate_poisson"),
                          (dict(image_exclude=(9,)), "image_exclude"), (dict(tissue_label=9), "tissue_label")):
        with pytest.raises(taoreg.InputError) as e:
            s.replace(**changes).check_regions(mesh.labels, mesh.source)
        assert e.value.marked == f"`{what}`: label 9 is not a region of the mesh {mesh.source} (regions: 1, 2)"
    with pytest.raises(taoreg.InputError, match=r"label 9 \(liver\) is not a region"):
        s.replace(E0={None: 10.0, 9: 30.0}, label_names={9: "liver"}).check_regions(mesh.labels, mesh.source)
    # where a registration meets its mesh, before any work on it
    from tests.helpers.meshes import ball_surface

    with pytest.raises(taoreg.InputError, match=r"^E_max: label 9 is not a region of the mesh"):
        taoreg.register(mesh, {2: ball_surface((6.0, 6.0, 6.0), 2.9)}, fix_outer_boundary=True, E_max={None: 1e4, 9: 100.0})
