"""checkpoint.h5: written through a fresh temporary name, read back and checksummed; a
damaged file, a cut-short write, a checkpoint without its checksum or of version 1 and a
restart under other settings or on other inputs refused."""
import os
import subprocess
import sys

import h5py
import numpy as np
import pytest

from taoreg import output
from taoreg.app import checkpoint
from taoreg.errors import InputError
from taoreg.inverse.settings import RegistrationSettings
from taoreg.inverse.state import RegistrationState


def state(n=50):
    rng = np.random.default_rng(7)
    return RegistrationState(
        labels=np.array([1, 2, 3]), E=np.array([10.0, 21.5, 7.25]), force_nodes=np.arange(n, dtype=np.int64),
        forces=rng.normal(size=(n, 3)), force_scale=0.7, cycle=2, phase="E", cycle_start_objective=3.5,
        history=[dict(cycle=1, E={1: 10.0, 2: 20.0}, rms_by_organ={2: 0.5})], reasons=[("E", 1, "converged")],
        forward_solves=12, adjoint_solves=11, n_nodes=400, n_tets=1500)


def test_written_state_reads_back_with_its_settings(tmp_path):
    path = str(tmp_path / "checkpoint.h5")
    record = checkpoint.settings_record(RegistrationSettings().replace(alternate_cycles=4))
    checkpoint.write(path, state(), record)
    back = checkpoint.read(path)
    assert np.array_equal(back.forces, state().forces) and back.cycle == 2 and back.phase == "E"
    assert back.settings == record and os.listdir(tmp_path) == ["checkpoint.h5"]


def test_a_damaged_checkpoint_is_refused(tmp_path):
    path = str(tmp_path / "checkpoint.h5")
    checkpoint.write(path, state())
    with h5py.File(path, "r+") as h5:  # most force rows zeroed, as a full disk left them
        f = h5["forces"][()]
        f[10:] = 0.0
        h5["forces"][...] = f
    with pytest.raises(InputError, match="damaged: its content does not match its checksum"):
        checkpoint.read(path)


def test_a_planted_symlink_at_the_old_temporary_name_is_not_written_through(tmp_path):
    target = tmp_path / "precious.txt"
    target.write_text("keep me")
    os.symlink(target, tmp_path / ".checkpoint.h5.tmp")
    checkpoint.write(str(tmp_path / "checkpoint.h5"), state())
    assert target.read_text() == "keep me"
    assert sorted(os.listdir(tmp_path)) == [".checkpoint.h5.tmp", "checkpoint.h5", "precious.txt"]


WRITE_UNDER_A_FILE_SIZE_LIMIT = """
import resource, signal, sys
from taoreg import output
from taoreg.app import checkpoint
from taoreg.errors import InputError
from tests.app.test_checkpoint import state
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
resource.setrlimit(resource.RLIMIT_FSIZE, (60_000, 60_000))
try:
    checkpoint.write(sys.argv[1], state(20000))
except InputError as exc:
    print(exc)
    sys.exit(2)
"""


def test_a_checkpoint_cut_short_is_refused_and_the_previous_one_kept(tmp_path):
    path = tmp_path / "checkpoint.h5"
    checkpoint.write(str(path), state())
    r = subprocess.run([sys.executable, "-c", WRITE_UNDER_A_FILE_SIZE_LIMIT, str(path)], capture_output=True,
                       text=True, timeout=120, cwd=os.path.dirname(os.path.dirname(os.path.dirname(__file__))))
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert r.stdout.startswith(f"cannot write {path}: it needs about") and "ulimit -f" in r.stdout
    assert checkpoint.read(str(path)).forces.shape == (50, 3)  # the previous one, intact
    assert os.listdir(tmp_path) == ["checkpoint.h5"]


def test_changed_settings_are_named():
    saved = checkpoint.settings_record(RegistrationSettings().replace(alternate_cycles=4, label_names={2: "p"}))
    same = RegistrationSettings().replace(alternate_cycles=4, label_names={2: "prostate"})
    assert checkpoint.changed_settings(saved, same) == []  # names change no number
    assert checkpoint.changed_settings(saved, same.replace(pressure_modes=3, alternate_cycles=5)) == [
        "alternate_cycles 4 -> 5", "pressure_modes 9 -> 3"]


def test_the_checksum_is_compulsory(tmp_path):
    path = str(tmp_path / "checkpoint.h5")
    checkpoint.write(path, state())
    with h5py.File(path, "r+") as h5:
        f = h5["forces"][()]
        f[10:] = 0.0
        h5["forces"][...] = f
        del h5.attrs["sha256"]  # the check is not disabled by removing it
    with pytest.raises(InputError, match=r"is damaged or not a taoreg checkpoint \(it has no checksum\)"):
        checkpoint.read(path)


def test_a_record_that_is_not_text_is_a_damaged_checkpoint_in_plain_words(tmp_path):
    path = str(tmp_path / "checkpoint.h5")
    checkpoint.write(path, state())
    with h5py.File(path, "r+") as h5:
        del h5["history"]
        h5["history"] = b"[\xff\xfe]"  # bytes a damaged disk block left
    with pytest.raises(InputError) as err:
        checkpoint.read(path)
    assert str(err.value) == (f"checkpoint {path} is damaged or not a taoreg checkpoint (its history record is "
                              f"not UTF-8 text)")


def test_a_checkpoint_of_version_1_is_refused_saying_why(tmp_path):
    path = str(tmp_path / "checkpoint.h5")
    checkpoint.write(path, state())
    with h5py.File(path, "r+") as h5:
        h5.attrs["version"] = 1
    with pytest.raises(InputError, match="earlier taoreg .checkpoint version 1., which did not record its inputs"):
        checkpoint.read(path)


def test_the_inputs_are_recorded_and_a_changed_one_named(tmp_path):
    ref = tmp_path / "ref.nii.gz"
    ref.write_bytes(b"reference labels")
    files = [("moving labels", str(tmp_path / "mov.nii.gz")), ("reference labels", str(ref)), ("landmarks", None)]
    (tmp_path / "mov.nii.gz").write_bytes(b"moving labels")
    record = checkpoint.input_record(files)
    assert set(record) == {"moving labels", "reference labels"}
    path = str(tmp_path / "checkpoint.h5")
    checkpoint.write(path, state(), {}, record)
    back = checkpoint.read(path)
    assert back.inputs == record and back.inputs["reference labels"]["sha256"] == output.sha256(str(ref))
    assert checkpoint.changed_inputs(back.inputs, checkpoint.input_record(files)) == []
    ref.write_bytes(b"other reference labels")
    now = checkpoint.input_record(files + [("landmarks", str(ref))])
    assert checkpoint.changed_inputs(back.inputs, now) == [f"landmarks {ref} added",
                                                           f"reference labels {ref} changed"]


def test_a_checkpoint_reading_other_files_is_refused(tmp_path, monkeypatch):
    """A planted checkpoint whose datasets live in other files (an external link, external
    storage) would make HDF5 read outside the folder: refused before any of it is read."""
    from tests.helpers.watch import plant_outside, untouched

    outside = plant_outside(tmp_path / "outside")
    path = str(tmp_path / "checkpoint.h5")
    checkpoint.write(path, state())
    with h5py.File(path, "r+") as h5:
        del h5["forces"]
        h5["forces"] = h5py.ExternalLink(os.path.join(outside, "other.h5"), "/forces")
    read = []
    real = h5py.File

    def spied(name, *args, **kwargs):
        read.append(os.path.abspath(str(name)))
        return real(name, *args, **kwargs)

    monkeypatch.setattr(h5py, "File", spied)
    with untouched(outside):
        with pytest.raises(InputError, match="its forces is not a dataset stored in it"):
            checkpoint.read(path)
    assert read == [os.path.abspath(path)]
    with real(path, "r+") as h5:
        del h5["forces"]
        h5.create_dataset("forces", shape=(50, 3), dtype="f8", external=[(os.path.join(outside, "id_rsa"), 0, 1200)])
    with pytest.raises(InputError, match="external or virtual storage"):
        checkpoint.read(path)


def test_an_input_that_is_not_a_regular_file_is_not_read_for_its_checksum(tmp_path):
    fifo = str(tmp_path / "fifo")
    os.mkfifo(fifo)  # reading it would wait for a writer for ever
    assert checkpoint.input_record([("moving labels", fifo)]) == {"moving labels": {"path": fifo, "sha256": None}}


def test_the_results_room_is_checked_once_the_mesh_is_known(tmp_path, monkeypatch):
    import shutil

    from taoreg.parallel import world

    monkeypatch.setattr(shutil, "disk_usage", lambda path: shutil._ntuple_diskusage(10, 10, 2 ** 20))
    save = checkpoint.saver(world(), str(tmp_path), results_bytes=lambda s: 100 * 2 ** 20 + s.n_nodes)
    try:
        with pytest.raises(InputError, match=r"the results of this mesh \(400 nodes, 1500 tetrahedra\) need about "
                                             r"100 MB, and the output folder .* has 1 MB free: free some space, "
                                             r"then resume with restart .*checkpoint.h5"):
            save(state())
    finally:
        output.claim(str(tmp_path))[0].release(keep=True)
    assert checkpoint.read(str(tmp_path / "checkpoint.h5")).cycle == 2  # written first: the run can resume
