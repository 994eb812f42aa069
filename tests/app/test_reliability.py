"""Reliability: solver trouble mid-run, a killed run resumed from its checkpoint, a restart
on other inputs, an error met by one MPI rank only, a checkpoint that cannot be written
under MPI."""
import json
import os
import shlex
import signal
import subprocess
import sys
import time
from types import SimpleNamespace

import h5py
import pytest

from tests.app.test_fuzz import label_arrays, register, write_image
from tests.helpers.cases import P, finished, make_case
from tests.helpers.cli import env, run_taoreg


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    return make_case(str(tmp_path_factory.mktemp("rel")), 4.0, 6.0, {P.BLADDER: 20.0, P.RECTUM: 15.0})


def summary(folder):
    with open(os.path.join(folder, "summary.json")) as fh:
        return json.load(fh)


# a path that does not stop early, and every phase a fresh TAO restart: resumable exactly
STEADY = ["-taoreg_alternate_cycles", "4", "-taoreg_alternate_rtol", "0", "-taoreg_rms_tol", "0",
          "-tao_blmvm_recycle", "0"]


def test_killed_run_resumes_to_the_same_result(case, tmp_path, taoreg_cli):
    whole = taoreg_cli(case + STEADY + ["-taoreg_output", str(tmp_path / "whole")])
    finished(whole, tmp_path / "whole")
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "taoreg", *case, *STEADY, "-taoreg_output", str(out)]
    proc = subprocess.Popen(cmd, env=env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ckpt = out / "checkpoint.h5"
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:
        if ckpt.exists():
            with h5py.File(ckpt, "r") as h5:
                if h5.attrs["cycle"] >= 2:
                    break
        time.sleep(0.05)
    assert proc.poll() is None, "the run ended before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    # nothing half-written: the previous checkpoint is intact, no result yet
    visible = sorted(p for p in os.listdir(out) if not p.startswith("."))
    assert visible == ["checkpoint.h5"], visible
    resumed = taoreg_cli(case + STEADY + ["-taoreg_output", str(out), "-taoreg_restart", str(ckpt)])
    finished(resumed, out)
    assert "resuming" in resumed.stdout
    a, b = summary(tmp_path / "whole"), summary(out)
    assert b["objective"] == pytest.approx(a["objective"], rel=1e-7)
    for k in a["E"]:
        assert b["E"][k] == pytest.approx(a["E"][k], rel=1e-7)
    assert b["iterations"] == a["iterations"]
    # the same checkpoint under other settings is refused, naming them, unless accepted
    other = ["-taoreg_alternate_cycles", "5"] + STEADY[2:] + ["-taoreg_output", str(tmp_path / "other"),
                                                             "-taoreg_restart", str(ckpt)]
    r = taoreg_cli(case + other)
    assert r.returncode == 2 and "written with other settings (alternate_cycles 4 -> 5)" in r.stderr, r.stderr
    assert not (tmp_path / "other").exists()


def test_restart_refuses_a_foreign_or_damaged_checkpoint(case, tmp_path, taoreg_cli):
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"not hdf5")
    r = taoreg_cli(case + ["-taoreg_restart", str(bad), "-taoreg_output", str(tmp_path / "o")])
    assert r.returncode == 2 and r.stderr.strip() == (f"taoreg: error: checkpoint {bad} is damaged or not a taoreg "
                                                      f"checkpoint (HDF5: unable to open file: file signature not found)")
    with h5py.File(tmp_path / "foreign.h5", "w") as h5:
        h5.attrs["version"] = 99
    r = taoreg_cli(case + ["-taoreg_restart", str(tmp_path / "foreign.h5"), "-taoreg_output", str(tmp_path / "o")])
    assert r.returncode == 2 and "not a taoreg checkpoint" in r.stderr


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A registration of the fuzz tests' label images (13,500 voxels, 1 cycle, about 4 s):
    its files and output folder."""
    d = tmp_path_factory.mktemp("tiny")
    mov, ref = label_arrays()
    moving, reference = write_image(d / "m.nii.gz", mov), write_image(d / "r.nii.gz", ref)
    ref[4:11, 10:18, 8:16] = 2  # the organ grown by a voxel
    other = write_image(d / "other.nii.gz", ref)
    out = d / "out"
    finished(run_taoreg(register(moving, reference) + ["-taoreg_output", str(out)]), out)
    return SimpleNamespace(moving=moving, reference=reference, other=other, out=out)


def test_a_restart_on_other_inputs_is_refused_naming_them(tiny, taoreg_cli):
    from taoreg.app import checkpoint, modes
    from taoreg.inverse.settings import RegistrationSettings

    ckpt = tiny.out / "checkpoint.h5"
    r = taoreg_cli(register(tiny.moving, tiny.other) + ["-taoreg_output", str(tiny.out), "-taoreg_restart", str(ckpt)])
    assert r.returncode == 2 and r.stderr.strip() == (
        f"taoreg: error: checkpoint {ckpt} was written for other inputs: reference labels {tiny.other} changed; "
        f"resume with the same inputs and options, or accept the changes with -taoreg_restart_changes"), r.stderr
    assert "meshed" not in r.stdout  # before any work
    # accepted when asked
    files = [("moving labels", tiny.moving), ("reference labels", tiny.other)]
    state = modes.resumable(str(ckpt), RegistrationSettings(), True, checkpoint.input_record(files))
    assert state.inputs["reference labels"]["path"] == tiny.reference


def test_a_run_that_will_replace_a_checkpoint_says_so(tiny, capsys):
    from taoreg import output
    from taoreg.app import modes
    from taoreg.parallel import world

    ckpt = tiny.out / "checkpoint.h5"
    try:
        modes.check_output(world(), str(tiny.out), restart=str(ckpt))  # resumed: nothing to say
        assert capsys.readouterr().out == ""
        output.claim(str(tiny.out))[0].release(keep=True)
        modes.check_output(world(), str(tiny.out))
        assert capsys.readouterr().out == (f"taoreg: {ckpt} exists (an earlier run's checkpoint): this run replaces "
                                           f"it; to resume that run instead, run with -taoreg_restart {ckpt}\n")
    finally:
        output.claim(str(tiny.out))[0].release(keep=True)


def test_the_room_needed_is_the_results_not_a_flat_50_mb(tiny, tmp_path, monkeypatch):
    """The estimate is an upper bound of what the run wrote, and a few MB, not the 52 MB a
    flat 50 MB margin asked."""
    import shutil

    from taoreg import output
    from taoreg.app import modes
    from taoreg.parallel import world

    # a folder with 10 MB free holds them
    images = modes.results_size(tiny.reference, tiny.moving)
    monkeypatch.setattr(modes.shutil, "disk_usage", lambda path: shutil._ntuple_diskusage(10, 10, 10 * 2 ** 20))
    modes.check_output(world(), str(tmp_path / "small"), images)
    output.claim(str(tmp_path / "small"))[0].release(keep=False)
    # what the run wrote, and its mesh's part counted once the mesh is known
    written = sum(os.path.getsize(tiny.out / n) for n in os.listdir(tiny.out))
    q = summary(tiny.out)["mesh_quality"]
    need = images + modes.mesh_results_size(q["nodes"], q["tetrahedra"], images=True)
    assert written <= need <= 4 * written and need < 8 * 2**20, (written, images, need)


def test_diverged_solve_keeps_the_best_result(case, tmp_path):
    out = tmp_path / "div"
    r = subprocess.run([sys.executable, "-m", "tests.helpers.faults", "diverge:30", *case,
                        "-taoreg_alternate_cycles", "6", "-taoreg_output", str(out)], env=env(), capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 3, r.stderr
    assert "stopped early, keeping the best parameters" in r.stderr and "DIVERGED" in r.stderr
    s = summary(out)
    assert s["converged"] is False and s["solver_failure"] is True
    assert "DIVERGED" in s["stop_reason"] and "options/direct.opts" in s["stop_reason"]  # what to try
    for organ, rms in s["surface_rms_mm"].items():
        assert rms < s["surface_rms_before_mm"][organ]  # the progress made before the failure is kept
    with h5py.File(out / "result.h5") as h5:
        # the best point evaluated, a line-search trial included: no worse than any iterate recorded
        assert s["objective"] <= h5["history/objective"][:].min() * (1 + 1e-9)


def test_error_on_one_rank_stops_every_rank(case, tmp_path):
    cmd = ["mpirun", "--oversubscribe", "-n", "2", sys.executable, "-m", "tests.helpers.faults", "rank:1:8", *case,
           "-taoreg_output", str(tmp_path / "mpi")]
    t0 = time.time()
    r = subprocess.run(cmd, env=env(), capture_output=True, text=True, timeout=300)
    assert time.time() - t0 < 300
    assert r.returncode != 0
    lines = [l for l in r.stderr.splitlines() if l.startswith("taoreg: error")]
    assert len(lines) == 1 and "rank 1" in lines[0] and "injected failure" in lines[0], r.stderr
    assert not (tmp_path / "mpi" / "summary.json").exists()


def test_sigint_on_one_rank_ends_the_whole_job(case, tmp_path):
    # rank 1 alone is interrupted mid-run; rank 0 then waits in a collective, so without an
    # abort the job would hang (the timeout fails the test)
    cmd = ["mpirun", "--oversubscribe", "-n", "2", sys.executable, "-m", "tests.helpers.faults", "sigint:1:8", *case,
           "-taoreg_output", str(tmp_path / "int")]
    r = subprocess.run(cmd, env=env(), capture_output=True, text=True, timeout=120)
    assert r.returncode != 0
    assert "taoreg: interrupted (rank 1)" in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert not (tmp_path / "int" / "summary.json").exists()


def test_a_checkpoint_that_cannot_be_written_ends_every_rank_with_one_line(case, tmp_path):
    # a file size limit (ulimit -f 50, in kB) below the checkpoint's 0.1 MB: rank 0, which
    # writes it, and rank 1 end alike, without MPI_Abort (OpenMPI's page for a non-zero exit
    # status, and its own complaint about its shared memory under the limit, remain)
    out = tmp_path / "mpi"
    run = shlex.join([sys.executable, "-m", "taoreg", *case, "-taoreg_output", str(out), "-taoreg_quiet"])
    cmd = ["mpirun", "--oversubscribe", "-n", "2", "bash", "-c", f"ulimit -f 50; exec {run}"]
    r = subprocess.run(cmd, env=env(), capture_output=True, text=True, timeout=300)
    lines = [l for l in r.stderr.splitlines() if l.startswith("taoreg: error")]
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert lines[0].startswith(f"taoreg: error: cannot write {out / 'checkpoint.h5'}: it needs about") and \
        "ulimit -f" in lines[0], r.stderr
    assert "MPI_ABORT" not in r.stderr and not out.exists()  # nothing written: the folder it made is gone
