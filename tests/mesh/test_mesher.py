"""The meshers' child process (taoreg.mesh.mesher): its replies and errors, interrupted, killed,
and contained (gmsh's FLTK writes nothing outside the mesher's folder)."""
import os
import signal
import time

import numpy as np
import pytest

from taoreg.errors import InputError
from taoreg.mesh.mesher import Mesher, MesherError
from tests.helpers.watch import Watched

# a box of tissue (code 1) with an organ (code 2) in it, CGAL's codes with their border of 0
CODES = np.pad(np.ones((12, 12, 12), np.uint8), 1)
CODES[5:10, 5:10, 5:10] = 2
CGAL = ((1.0, 1.0, 1.0), 2.0, 0.5, 25.0, 3.0, 30.0, 0)


def test_a_task_runs_and_its_errors_come_back():
    with Mesher() as mesher:
        points, tets, refs = mesher("cgal", CODES, *CGAL)
        assert points.shape[1] == 3 and tets.shape[1] == 4 and len(np.unique(refs)) == 2
        with pytest.raises(InputError, match="^CGAL could not mesh it"):  # a task's InputError, as it is
            mesher("cgal", CODES, "not voxel sizes", *CGAL[1:])
        with pytest.raises(MesherError, match="AttributeError|has no attribute"):  # any other error: its message
            mesher("fill", points, None, [2], None, 1.0, 8.0, 0.3, 4.0)
        again, _, _ = mesher("cgal", CODES, *CGAL)  # the child serves on after an error
        assert np.array_equal(again, points)
        folder = mesher.folder
    assert not os.path.exists(folder)


def test_a_killed_mesher_is_one_error_and_the_next_task_gets_a_new_one():
    import threading

    big = np.pad(np.ones((60, 60, 60), np.uint8), 1)
    big[15:45, 15:45, 15:45] = 2
    with Mesher() as mesher:
        first = mesher.proc
        timer = threading.Timer(0.5, first.kill)
        timer.start()
        with pytest.raises(MesherError, match="the mesher was killed"):
            mesher("cgal", big, (1.0, 1.0, 1.0), 0.8, 0.2, 25.0, 3.0, 30.0, 0)  # seconds of CGAL
        timer.join()
        points, _, _ = mesher("cgal", CODES, *CGAL)
        assert mesher.proc is not first and len(points)


def fltk_preferences():
    """The files gmsh's FLTK writes its preferences to (the system's, and the user's)."""
    return ["/etc/fltk/fltk.org/fltk.prefs", os.path.expanduser("~/.fltk/fltk.org/fltk.prefs")]


def test_gmsh_writes_nothing_outside_the_mesher_folder(tmp_path, monkeypatch):
    """gmsh (its FLTK) writes its preferences when it starts, to ~/.fltk and, as root, to
    /etc/fltk: the child's HOME is in its own folder, and a child of root runs as nobody."""
    from taoreg.mesh import grading
    from taoreg.mesh.cgal import run_cgal
    from taoreg.mesh.tetmesh import make_mesh

    home = tmp_path / "home"
    home.mkdir()
    monkeypatch.setenv("HOME", str(home))
    watch = Watched(home)
    before = {p: os.stat(p).st_mtime_ns if os.path.exists(p) else None for p in fltk_preferences()}
    points, tets, refs = run_cgal(CODES, *CGAL)
    mesh = make_mesh(points, tets, refs)
    with Mesher() as mesher:
        assert mesher.proc.pid
        result, why = grading.graded(mesh.points, mesh.tets, mesh.regions, [int(refs.max())], 2.0, 0.3, 6.0,
                                     gmsh=lambda *a: mesher("fill", *a))
        assert why is None and len(result[1])
        if os.geteuid() == 0:
            with open(f"/proc/{mesher.proc.pid}/status") as fh:
                uid = next(l.split()[1] for l in fh if l.startswith("Uid:"))
            assert uid == "65534"
    watch.check()
    for path, mtime in before.items():  # /etc/fltk as root, and the real HOME's
        assert (os.stat(path).st_mtime_ns if os.path.exists(path) else None) == mtime, path


DATA = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "data")


def test_sigint_while_a_run_meshes(tmp_path):
    """Ctrl-C while CGAL meshes (a mesh of tens of seconds): `taoreg: interrupted` at once,
    exit status 130, no mesher left running, no output folder, the user's HOME untouched."""
    import subprocess
    import sys

    from tests.helpers.cli import env

    labels = os.path.join(DATA, "pelvic_ct_labels.nii.gz")
    home = tmp_path / "home"
    home.mkdir()
    watch = Watched(home)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "taoreg", "-taoreg_moving_labels", labels, "-taoreg_reference_labels", labels,
           "-taoreg_organs", "1,2,3", "-taoreg_tissue_label", "4", "-taoreg_fixed_labels", "5",
           "-taoreg_mesh_size", "2", "-taoreg_output", str(out)]
    proc = subprocess.Popen(cmd, env=env(HOME=str(home)), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    while time.time() < deadline and not children(proc.pid):
        time.sleep(0.05)
    mesher = children(proc.pid)
    assert mesher, "no mesher started"
    time.sleep(1.0)  # CGAL at work
    proc.send_signal(signal.SIGINT)
    t0 = time.time()
    _, err = proc.communicate(timeout=30)
    assert time.time() - t0 < 3.0
    assert proc.returncode == 130 and "taoreg: interrupted" in err and "Traceback" not in err, err
    assert not any(os.path.exists(f"/proc/{pid}") for pid in mesher)
    assert not out.exists()
    watch.check()


def children(pid):
    """The process ids of pid's meshers (its child processes running taoreg.mesh.mesher; an
    MPI singleton has others)."""
    found = []
    try:
        with open(f"/proc/{pid}/task/{pid}/children") as fh:
            for child in fh.read().split():
                with open(f"/proc/{child}/cmdline", "rb") as cmd:
                    if b"taoreg.mesh.mesher" in cmd.read():
                        found.append(int(child))
    except OSError:
        pass
    return found
