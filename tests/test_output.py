"""Writing results (taoreg.output): one run per output folder, sets committed through a journal."""
import json
import os
import subprocess
import sys

import pytest

from taoreg import output
from taoreg.errors import InputError

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TRY_LOCK = "import sys; from taoreg import output; output.claim(sys.argv[1])"


def test_a_second_process_cannot_write_into_a_folder_a_run_holds(tmp_path):
    assert output.claim(str(tmp_path))[1]
    try:
        r = subprocess.run([sys.executable, "-c", TRY_LOCK, str(tmp_path)], capture_output=True, text=True,
                           cwd=ROOT, timeout=60)
        assert r.returncode != 0 and f"is in use by another taoreg run (process {os.getpid()})" in r.stderr
    finally:
        output.claim(str(tmp_path))[0].release(keep=True)
    r = subprocess.run([sys.executable, "-c", TRY_LOCK, str(tmp_path)], capture_output=True, text=True, cwd=ROOT,
                       timeout=60)
    assert r.returncode == 0, r.stderr  # released: free again


def test_a_commit_killed_between_its_renames_is_completed_by_the_next_staging(tmp_path, monkeypatch):
    folder = str(tmp_path)
    with output.Staging(folder) as st:
        for name in ("a.txt", "b.txt", "summary.json"):
            open(st.path(name), "w").write("old " + name)
    st = output.Staging(folder)
    for name in ("a.txt", "b.txt", "summary.json"):
        open(st.path(name), "w").write("new " + name)
    real, moved = os.replace, []

    def killed_after_one(src, dst):
        if len(moved) == 1 and not dst.endswith(output.JOURNAL):
            raise KeyboardInterrupt  # as if the process died here
        real(src, dst)
        if not dst.endswith(output.JOURNAL):
            moved.append(dst)

    monkeypatch.setattr(os, "replace", killed_after_one)
    with pytest.raises(KeyboardInterrupt):
        st.commit()
    monkeypatch.undo()
    output.claim(folder)[0].release(keep=True)  # the dead run's lock goes with its process
    assert os.path.exists(os.path.join(folder, output.JOURNAL))
    assert open(os.path.join(folder, "a.txt")).read() == "new a.txt"  # a mixed set, for now
    assert open(os.path.join(folder, "summary.json")).read() == "old summary.json"
    output.Staging(folder).abort()  # any next write into the folder rolls the commit forward
    for name in ("a.txt", "b.txt", "summary.json"):
        assert open(os.path.join(folder, name)).read() == "new " + name
    # and, a set having gone in, removes the lock the dead run left
    assert sorted(os.listdir(folder)) == ["a.txt", "b.txt", "summary.json"]


def test_the_summary_is_committed_last_and_lists_its_set(tmp_path):
    order = []
    real = os.replace
    st = output.Staging(str(tmp_path))
    for name in ("z.h5", "summary.json", "a.nii.gz"):
        open(st.path(name), "w").write(name)
    manifest = st.manifest()
    try:
        os.replace = lambda s, d: (order.append(os.path.basename(d)), real(s, d))
        st.commit()
    finally:
        os.replace = real
    assert [n for n in order if n != output.JOURNAL][-1] == "summary.json"
    assert manifest["a.nii.gz"] == output.sha256(str(tmp_path / "a.nii.gz"))
    with pytest.raises(InputError):  # a folder that cannot hold a lock file
        output.claim("/proc")
    json.dumps(manifest)


WRITE_A_SET_UNDER_A_FILE_SIZE_LIMIT = """
import resource, signal, sys
import numpy as np
from taoreg import output
from taoreg.errors import InputError
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
resource.setrlimit(resource.RLIMIT_FSIZE, (100_000, 100_000))
try:
    with output.Staging(sys.argv[1]) as st:
        output.write_result(st.path("result.h5"), st.path("result.xdmf"), np.zeros((40000, 3)),
                            np.zeros((1000, 4), dtype=np.int64))
except InputError as exc:
    print(exc)
    sys.exit(2)
"""


def test_a_full_disk_is_one_line_and_leaves_no_result(tmp_path):
    r = subprocess.run([sys.executable, "-c", WRITE_A_SET_UNDER_A_FILE_SIZE_LIMIT, str(tmp_path)],
                       capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert r.returncode == 2, (r.stdout, r.stderr)
    # refused before HDF5 starts a file it could not finish (cut short, it crashes the process at exit)
    assert r.stdout.startswith(f"cannot write {tmp_path / 'result.h5'}: it needs about 1.1 MB and the file size "
                               f"limit (ulimit -f) is 0.095 MB") and "Traceback" not in r.stderr
    assert os.listdir(tmp_path) == []  # nor the lock file the failed write had made


def test_an_output_folder_without_room_is_refused_before_any_work(tmp_path, monkeypatch):
    import shutil

    from taoreg.app import modes
    from taoreg.parallel import world

    monkeypatch.setattr(modes.shutil, "disk_usage", lambda path: shutil._ntuple_diskusage(10, 10, 2 ** 20))
    with pytest.raises(InputError, match=r"the results need about 100 MB, and .* has 1 MB free"):
        modes.check_output(world(), str(tmp_path / "out"), 100 * 2 ** 20)
    assert not (tmp_path / "out").exists()


def test_an_hdf5_write_error_is_one_line_and_nan_reads_back(tmp_path, monkeypatch):
    import h5py
    import numpy as np

    pts, tets = np.zeros((4, 3)), np.array([[0, 1, 2, 3]])
    output.write_result(str(tmp_path / "r.h5"), str(tmp_path / "r.xdmf"), pts, tets,
                        groups={"history": {"objective": np.array([1.0, np.nan])}})  # NaN is data, not damage

    def fails(self, name, **kw):
        raise RuntimeError("Can't decrement id ref count (unable to extend file properly)")

    monkeypatch.setattr(h5py.Group, "create_dataset", fails)
    with pytest.raises(InputError, match=r"cannot write .*s.h5: Can't decrement id ref count"):
        output.write_result(str(tmp_path / "s.h5"), str(tmp_path / "s.xdmf"), pts, tets)


def test_an_error_names_a_staged_file_where_it_would_have_been(tmp_path, monkeypatch):
    import numpy as np
    import SimpleITK as sitk

    from taoreg.imaging import io

    def full(image, path, compress):
        raise RuntimeError("ITK ERROR: ImageFileWriter: File too large")

    monkeypatch.setattr(io.sitk, "WriteImage", full)
    with pytest.raises(InputError) as err:
        with output.Staging(str(tmp_path)) as st:
            io.write_image(sitk.GetImageFromArray(np.zeros((4, 4, 4))), st.path("displacement.nii.gz"))
    message = str(err.value)
    assert message.startswith(f"cannot write image {tmp_path / 'displacement.nii.gz'}: ") and ".taoreg-" not in message
    assert os.listdir(tmp_path) == []



def test_stl_surfaces_say_in_their_header_that_they_are_lps_mm(tmp_path):
    """Issue 32: 3D Slicer reads SPACE=LPS (or RAS) in an STL header; the rest says the unit.
    The file still reads back as binary STL (a header starting "solid" would mark ASCII)."""
    import meshio
    import numpy as np

    vertices, triangles = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.5]]), [[0, 2, 1], [0, 1, 3], [0, 3, 2],
                                                                                      [1, 2, 3]]
    output.write_stl(str(tmp_path / "s.stl"), vertices, triangles)
    header = (tmp_path / "s.stl").read_bytes()[:80]
    assert b"SPACE=LPS" in header and b" mm " in header and not header.startswith(b"solid")
    back = meshio.read(str(tmp_path / "s.stl"))
    assert np.allclose(back.points[back.cells_dict["triangle"]], vertices[np.array(triangles)])
