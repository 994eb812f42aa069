"""What a run records of itself (issue 32): the versions, the command line, every option in
effect with its source and each input's SHA-256 in summary.json and taoreg.log, and
options_used.opts, which repeats the run given back alone."""
import json
import os

import h5py
import meshio
import numpy as np
import pytest

from taoreg import __version__
from taoreg.output import LOCK, sha256
from tests.helpers.cases import finished
from tests.helpers.cli import run_taoreg
from tests.helpers.meshes import ball_surface, cube_with_organ
from tests.helpers.watch import untouched


def test_a_run_records_what_it_ran_and_repeats_from_its_options_used_opts_alone(tmp_path):
    case, out, elsewhere = tmp_path / "my case", tmp_path / "out", tmp_path / "elsewhere"
    case.mkdir()
    elsewhere.mkdir()
    m, ball = cube_with_organ(), ball_surface((6.3, 5.8, 6.1), 2.9)
    meshio.write(case / "cube.vtu", meshio.Mesh(m.points, [("tetra", m.tets)], cell_data={"region": [m.regions]}))
    meshio.write(case / "ball.stl", meshio.Mesh(ball.vertices, [("triangle", ball.triangles)]))
    (case / "run.opts").write_text("-taoreg_fix_outer_boundary\n-taoreg_distance_spacing 0.5  # finer maps\n"
                                   "-tao_blmvm_recycle 0\n")
    # relative paths, through a folder whose name has a space; options from a file, the command line,
    # defaults (the output folder's too: ./out)
    r = run_taoreg(["-taoreg_moving_mesh", "my case/cube.vtu", "-taoreg_reference_surfaces", "2:my case/ball.stl",
                    "-options_file", "my case/run.opts", "-taoreg_alternate_cycles", "2"], cwd=tmp_path)
    s = finished(r, out)
    p = s["provenance"]
    assert p["versions"]["taoreg"] == __version__ and p["working_folder"] == str(tmp_path) and p["ranks"] == 1
    assert p["command_line"][-4:] == ["-options_file", "my case/run.opts", "-taoreg_alternate_cycles", "2"]
    options, opts = p["options"], "options file my case/run.opts"
    assert options["-taoreg_alternate_cycles"] == {"value": "2", "source": "command line"}
    assert options["-taoreg_moving_mesh"] == {"value": str(case / "cube.vtu"), "source": "command line"}  # absolute
    assert options["-taoreg_output"] == {"value": str(out), "source": "default"}  # the default made absolute too
    assert f"\n-taoreg_output {out}  # default\n" in (out / "options_used.opts").read_text()
    assert options["-taoreg_distance_spacing"] == {"value": "0.5", "source": f"{opts}, line 2"}
    assert options["-taoreg_fix_outer_boundary"] == {"value": None, "source": f"{opts}, line 1"}
    assert options["-taoreg_rms_tol"] == {"value": "0.001", "source": "default"}
    assert options["-taoreg_tissue_label"]["source"].startswith("default: the largest label")  # computed
    assert "-taoreg_mesh_size" not in options  # not read by a mesh registration
    assert p["petsc_options"] == {"-tao_blmvm_recycle": {"value": "0", "source": f"{opts}, line 3"}}
    assert p["inputs"] == {"moving mesh": {"path": "my case/cube.vtu", "sha256": sha256(str(case / "cube.vtu"))},
                           "reference surface 2": {"path": "my case/ball.stl",
                                                   "sha256": sha256(str(case / "ball.stl"))}}
    head = (out / "taoreg.log").read_text().split("# console:\n")[0]
    for line in (f"# taoreg {__version__} (petsc4py ", f"#   -taoreg_distance_spacing 0.5  ({opts}, line 2)",
                 f"#   -tao_blmvm_recycle 0  ({opts}, line 3)",
                 f"#   moving mesh: my case/cube.vtu {sha256(str(case / 'cube.vtu'))}"):
        assert line in head, head
    # the checkpoint and options_used.opts are listed with the set, by SHA-256
    assert {n: sha256(str(out / n)) for n in ("checkpoint.h5", "options_used.opts")}.items() <= s["files"].items()
    with h5py.File(out / "result.h5") as h5:
        U = h5["point_data/displacement"][:]
    # again from elsewhere, given only its options_used.opts: the same run, the same results; and
    # the lock a killed run (or taoreg before issue 32) left is removed by the run that finishes
    assert not (out / LOCK).exists()
    (out / LOCK).write_text("123\n")
    with untouched(case, tmp_path, ignore={"out"}):
        again = run_taoreg(["-options_file", str(out / "options_used.opts")], cwd=elsewhere)
    s2 = finished(again, out)
    assert not (out / LOCK).exists()
    assert abs(s2["objective"] - s["objective"]) <= 1e-10 * s["objective"]
    with h5py.File(out / "result.h5") as h5:
        assert np.abs(h5["point_data/displacement"][:] - U).max() <= 1e-10 * np.abs(U).max()
    used = s2["provenance"]["options"]
    assert {n: v["value"] for n, v in used.items()} == {n: v["value"] for n, v in options.items()}
    assert all(v["source"].startswith(f"options file {out / 'options_used.opts'}, line ") for v in used.values()
               if v["value"] is not None or not v["source"].startswith("default"))
    assert not os.listdir(elsewhere)
    assert json.loads((out / "summary.json").read_text())["provenance"]["working_folder"] == str(elsewhere)


@pytest.mark.mpi
def test_the_record_holds_the_options_any_rank_read_and_rank_0_writes_it(monkeypatch):
    """Collective: an option read on one rank only is in the record (rank 0 alone reads the
    inputs' options); rank 0 has the Provenance, the other ranks None."""
    from petsc4py import PETSc

    from taoreg.app import provenance, startup
    from taoreg.app.options import AppOptions
    from taoreg.app.table import OPTIONS, PREFIX

    comm, db = PETSc.COMM_WORLD.tompi4py(), PETSc.Options()
    db.setValue("taoreg_margin", "5")
    monkeypatch.setitem(startup.STARTED, "options", {"taoreg_margin": ("taoreg_margin", "5", "options file a.opts, line 1"),
                                                     "tao_max_it": ("tao_max_it", "7", "")})
    try:
        o = AppOptions(OPTIONS, PREFIX, db)
        o["margin" if comm.rank == 0 else "mesh_size"]
        p = provenance.run_provenance(comm, o, {"moving labels": {"path": "m.nii.gz", "sha256": "ab"}})
    finally:
        db.delValue("taoreg_margin")
    if comm.rank != 0:
        assert p is None
        return
    options = p.record["options"]
    assert options["-taoreg_margin"] == {"value": "5", "source": "options file a.opts, line 1"}
    assert ("-taoreg_mesh_size" in options) == (comm.size > 1)
    assert p.record["petsc_options"] == {"-tao_max_it": {"value": "7", "source": "command line"}}
    text = p.files[provenance.OPTIONS_USED]
    assert "\n-taoreg_margin 5  # options file a.opts, line 1\n" in text and "\n-tao_max_it 7  # command line\n" in text
    assert "#   moving labels: m.nii.gz ab\n" in p.head and p.record["ranks"] == comm.size


def test_a_folder_input_is_hashed_as_the_sorted_list_of_its_files(tmp_path):
    """A DICOM series folder: the SHA-256 of its files' 'NAME SHA-256' lines, sorted by name
    (a sub-folder and a link are not entered), so that a changed slice changes it."""
    import hashlib

    from taoreg.app.checkpoint import input_record

    series = tmp_path / "dcm"
    (series / "sub").mkdir(parents=True)
    for name, data in (("IM2.dcm", b"two"), ("IM1.dcm", b"one")):
        (series / name).write_bytes(data)
    os.symlink(series / "IM1.dcm", series / "link.dcm")
    lines = "".join(f"{n} {hashlib.sha256(d).hexdigest()}\n" for n, d in (("IM1.dcm", b"one"), ("IM2.dcm", b"two")))
    record = input_record([("moving image", str(series)), ("landmarks", None)])
    assert record == {"moving image": {"path": str(series), "sha256": hashlib.sha256(lines.encode()).hexdigest()}}
    (series / "IM2.dcm").write_bytes(b"changed")
    assert input_record([("moving image", str(series))])["moving image"]["sha256"] != record["moving image"]["sha256"]


def test_every_default_written_into_options_used_opts_reads_back_as_itself(monkeypatch, tmp_path):
    """Table-driven: every option of the table, read by a run and given by nobody, written
    into options_used.opts and read back (as the start reads an options file) is its default
    again, a path's made absolute (not `-taoreg_output out`, which repeated from another
    folder wrote there; not `-taoreg_dicom_series none`, read back as the UID 'none')."""
    from taoreg.app import provenance, startup
    from taoreg.app.options import AppOptions
    from taoreg.app.sources import OptionsReader
    from taoreg.app.table import OPTIONS, PREFIX

    class Database:  # the options database's two calls AppOptions makes, over {name: value}
        def __init__(self, names):
            self.names = names

        def hasName(self, key):  # noqa: N802 - PETSc's
            return key.lower() in self.names

        def getString(self, key, default):  # noqa: N802
            return self.names[key.lower()][1]

    class OneRank:
        def allgather(self, x):
            return [x]

    monkeypatch.setitem(startup.STARTED, "options", {})  # nothing given
    monkeypatch.chdir(tmp_path)
    run = AppOptions(OPTIONS, PREFIX, Database({}))
    run.read.update(OPTIONS)
    text = provenance.options_file(provenance.options_in_effect(OneRank(), run), ["taoreg"], "now")
    assert f"\n-{PREFIX}output {tmp_path / 'out'}  # default\n" in text
    reader = OptionsReader({})
    reader.lines(text, provenance.OPTIONS_USED)
    assert reader.names and all(where.startswith("options file") for _, _, where in reader.names.values())
    back = AppOptions(OPTIONS, PREFIX, Database(reader.names))
    for name, opt in OPTIONS.items():
        default = os.path.abspath(opt.default) if opt.kind == "path" and opt.default else opt.default
        assert back[name] == default, (name, reader.names.get(PREFIX + name.lower()))
