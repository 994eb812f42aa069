"""Containment (issue 29): nothing outside the output folder is read, written, moved or
deleted because of what is planted inside it (a lock, a commit journal, a staging folder,
a checkpoint's temporary file), and a run refused for bad input leaves nothing behind.

Each test watches a folder beside the output folder (tests.helpers.watch) that must stay
untouched.  The command-line runs are the forward simulation of meshes/box_inclusion.msh
(about 2 s each)."""
import json
import os
import subprocess
import sys

import pytest

from taoreg import output
from taoreg.errors import InputError
from tests.helpers.cli import ROOT, run_taoreg
from tests.helpers.watch import plant_outside, untouched

MESH = os.path.join(ROOT, "meshes", "box_inclusion.msh")
FORWARD = ["-taoreg_mode", "forward", "-taoreg_moving_mesh", MESH, "-taoreg_fix_outer_boundary",
           "-taoreg_E0", "10,2:30", "-taoreg_pressure", "2:2.0"]
TRY_LOCK = "import sys; from taoreg import output; output.claim(sys.argv[1])"


@pytest.fixture
def place(tmp_path):
    """(the output folder, made; the watched folder beside it, with a user's files)."""
    out = tmp_path / "out"
    out.mkdir()
    return out, plant_outside(tmp_path / "outside")


def one_line(r, *words):
    """A run refused with one line, exit status 2, naming every word."""
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and lines[0].startswith("taoreg: error: "), r.stderr
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


# ------------------------------------------------------------------ the lock
@pytest.mark.parametrize("target", ["notes.txt", "new.txt"])
def test_a_lock_planted_as_a_symlink_is_refused_not_followed(place, tmp_path, target):
    out, outside = place
    os.symlink(os.path.join(outside, target), out / output.LOCK)  # to a user's file, or dangling
    with untouched(outside, tmp_path, ignore={"out"}):
        r = run_taoreg(FORWARD + ["-taoreg_output", str(out)], timeout=120)
        one_line(r, output.LOCK, "symbolic link", "remove it")
        with pytest.raises(InputError, match="symbolic link"):  # the library's writes likewise
            output.Staging(str(out))
    assert os.listdir(out) == [output.LOCK]


def test_a_lock_that_is_not_a_regular_file_is_refused(place):
    out, _ = place
    os.mkfifo(out / output.LOCK)
    with pytest.raises(InputError, match="not a regular file"):
        output.Staging(str(out))


def test_a_lock_planted_as_a_hard_link_is_refused(place, tmp_path):
    """O_NOFOLLOW stops symbolic links only: a hard link to a user's file had it emptied and
    given the run's process id."""
    out, outside = place
    os.link(os.path.join(outside, "notes.txt"), out / output.LOCK)
    with untouched(outside, tmp_path, ignore={"out"}):
        with pytest.raises(InputError, match="hard link"):
            output.Staging(str(out))


def test_a_folder_in_the_way_of_a_result_leaves_the_previous_set_whole(place):
    """A result whose name is a folder is refused before the journal is written: no set is
    half committed (the others in, summary.json lost), and the message names it."""
    out, _ = place
    with output.Staging(str(out)) as st:
        for name in ("a.txt", "c.txt", "summary.json"):
            open(st.path(name), "w").write("old")
    os.mkdir(out / "b.txt")
    st = output.Staging(str(out))
    for name in ("a.txt", "b.txt", "c.txt", "summary.json"):
        open(st.path(name), "w").write("new")
    with pytest.raises(InputError, match="holds a folder b.txt where a result goes"):
        with st:
            pass
    assert all(open(out / n).read() == "old" for n in ("a.txt", "c.txt", "summary.json"))
    assert not (out / output.JOURNAL).exists()


def test_the_folder_is_held_from_the_up_front_check(tmp_path):
    from taoreg.app import modes
    from taoreg.parallel import world

    out = tmp_path / "out"
    modes.check_output(world(), str(out))  # what a run does before any work
    try:
        r = subprocess.run([sys.executable, "-c", TRY_LOCK, str(out)], capture_output=True, text=True, cwd=ROOT,
                           timeout=60)
        assert r.returncode != 0 and f"is in use by another taoreg run (process {os.getpid()})" in r.stderr
    finally:
        output.claim(str(out))[0].release(keep=False)
    assert not out.exists()  # nothing was committed: the folder it made goes with the claim


def test_a_run_refused_after_the_check_leaves_nothing(tmp_path):
    out = tmp_path / "a" / "b"
    r = run_taoreg(FORWARD[:3] + [str(tmp_path / "missing.msh")] + FORWARD[4:] + ["-taoreg_output", str(out)],
                   timeout=120)
    one_line(r, "missing.msh")
    assert os.listdir(tmp_path) == []  # neither the folders nor the lock file it had made
    # a folder that was there, with a previous run's lock, stays as it was
    (tmp_path / "kept").mkdir()
    (tmp_path / "kept" / output.LOCK).write_text("123\n")
    r = run_taoreg(FORWARD[:3] + [str(tmp_path / "missing.msh")] + FORWARD[4:] + ["-taoreg_output",
                                                                                  str(tmp_path / "kept")], timeout=120)
    one_line(r, "missing.msh")
    assert os.listdir(tmp_path / "kept") == [output.LOCK]


# ------------------------------------------------------------------ the output folder itself
def test_a_dangling_symlink_as_the_output_folder_is_refused_up_front(tmp_path):
    os.symlink(tmp_path / "nowhere", tmp_path / "out")
    r = run_taoreg(FORWARD + ["-taoreg_output", str(tmp_path / "out")], timeout=120)
    one_line(r, "-taoreg_output", "symbolic link", "does not exist")
    assert "solved" not in r.stdout and sorted(os.listdir(tmp_path)) == ["out"]
    # a symlink to a folder is the user's choice: the results go there
    (tmp_path / "real").mkdir()
    os.symlink(tmp_path / "real", tmp_path / "link")
    r = run_taoreg(FORWARD + ["-taoreg_output", str(tmp_path / "link")], timeout=120)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "real" / "summary.json").exists()


def test_a_file_as_the_output_folder_is_refused_by_the_library(tmp_path):
    path = tmp_path / "taken"
    path.write_text("a file")
    with pytest.raises(InputError, match=f"the output folder {path} is a file, not a folder"):
        output.Staging(str(path))
    with pytest.raises(InputError, match=f"{path} is not a folder"):
        output.Staging(str(path / "sub"))
    assert path.read_text() == "a file"


# ------------------------------------------------------------------ the commit journal
def journal(out, entry):
    (out / output.JOURNAL).write_text(json.dumps(entry) if not isinstance(entry, str) else entry)


def refused(out, watched, tmp_path):
    """Staging into out is refused in one line naming the journal, which stays."""
    with untouched(watched, tmp_path, ignore={"out"}):
        before = sorted(os.listdir(out))
        with pytest.raises(InputError) as err:
            output.Staging(str(out))
        assert str(out / output.JOURNAL) in str(err.value) and "\n" not in str(err.value)
        assert sorted(os.listdir(out)) == before  # the journal is left for the user to remove
    return str(err.value)


@pytest.mark.parametrize("staging", ["..", ".", "", "/", "../outside", ".taoreg-", "x/.taoreg-abc", 7])
def test_a_journal_naming_a_staging_folder_outside_is_refused(place, tmp_path, staging):
    out, outside = place
    journal(out, {"staging": staging, "files": []})
    assert "staging" in refused(out, outside, tmp_path)


def test_a_journal_whose_staging_folder_is_a_symlink_is_refused(place, tmp_path):
    out, outside = place
    os.symlink(outside, out / ".taoreg-abc12345")
    journal(out, {"staging": ".taoreg-abc12345", "files": ["id_rsa"]})
    assert "symbolic link" in refused(out, outside, tmp_path)
    assert not (out / "id_rsa").exists()


@pytest.mark.parametrize("name", ["../notes.txt", "sub/data.csv", "..", ".", "", "a\0b", output.LOCK, 3])
def test_a_journal_naming_a_file_that_is_not_a_plain_name_is_refused(place, tmp_path, name):
    out, outside = place
    (out / ".taoreg-abc12345").mkdir()
    journal(out, {"staging": ".taoreg-abc12345", "files": [name]})
    refused(out, outside, tmp_path)


def test_a_journal_naming_a_staged_symlink_is_refused(place, tmp_path):
    out, outside = place
    (out / ".taoreg-abc12345").mkdir()
    os.symlink(os.path.join(outside, "id_rsa"), out / ".taoreg-abc12345" / "summary.json")
    journal(out, {"staging": ".taoreg-abc12345", "files": ["summary.json"]})
    assert "symbolic link" in refused(out, outside, tmp_path)
    assert not (out / "summary.json").exists()


@pytest.mark.parametrize("text", ["not json", "[1, 2]", '{"staging": ".taoreg-abc12345"}'])
def test_a_journal_taoreg_did_not_write_is_refused_and_left(place, tmp_path, text):
    out, outside = place
    journal(out, text)
    refused(out, outside, tmp_path)


def test_a_journal_planted_as_a_symlink_is_not_read(place, tmp_path):
    out, outside = place
    os.symlink(os.path.join(outside, "notes.txt"), out / output.JOURNAL)
    assert "symbolic link" in refused(out, outside, tmp_path)


def test_a_planted_journal_is_refused_before_any_work(place, tmp_path):
    out, outside = place
    journal(out, {"staging": "..", "files": []})
    with untouched(outside, tmp_path, ignore={"out"}):
        r = run_taoreg(FORWARD + ["-taoreg_output", str(out)], timeout=120)
        one_line(r, output.JOURNAL, "remove it")
    assert "solved" not in r.stdout


def test_stale_staging_folders_are_removed_but_a_symlink_of_their_name_is_not_followed(place, tmp_path):
    out, outside = place
    (out / ".taoreg-stale123").mkdir()
    (out / ".taoreg-stale123" / "result.h5").write_text("half written")
    os.symlink(os.path.join(outside, "sub"), out / ".taoreg-link1234")
    with untouched(outside, tmp_path, ignore={"out"}):
        output.Staging(str(out)).abort()
    assert os.listdir(out) == [".taoreg-link1234"]  # (and the lock file the aborted Staging made is gone)


# ------------------------------------------------------------------ a checkpoint's temporary files
def test_stale_checkpoint_temporaries_are_removed_at_the_start_of_a_run(place, tmp_path):
    from taoreg.app import modes
    from taoreg.parallel import world

    out, outside = place
    (out / ".checkpoint.h5.k1ll3d_x.tmp").write_bytes(b"\x89HDF cut short")
    os.symlink(os.path.join(outside, "notes.txt"), out / ".checkpoint.h5.l1nk0000.tmp")
    (out / "my.checkpoint.h5.tmp").write_text("not taoreg's")
    with untouched(outside, tmp_path, ignore={"out"}):
        modes.check_output(world(), str(out))
        output.claim(str(out))[0].release(keep=True)
    assert sorted(os.listdir(out)) == [".checkpoint.h5.l1nk0000.tmp", output.LOCK, "my.checkpoint.h5.tmp"]


@pytest.mark.parametrize("planted", ["symlink", "hard link"])
def test_a_checkpoint_planted_as_a_link_is_not_read_into_the_summarys_files(place, tmp_path, planted):
    """summary.json's `files` lists checkpoint.h5 by SHA-256 only when it is a regular file with
    one name: a link to a user's file outside is not read (os.path.isfile followed it)."""
    out, outside = place
    (os.symlink if planted == "symlink" else os.link)(os.path.join(outside, "id_rsa"), out / "checkpoint.h5")
    (out / "listed.h5").write_bytes(b"a checkpoint")
    record = output.Provenance({}, listed=("checkpoint.h5", "listed.h5", "missing.h5"))
    with untouched(outside, tmp_path, ignore={"out"}):
        st = output.Staging(str(out))
        try:
            files = record.manifest(st)
        finally:
            st.abort()
    assert files == {"listed.h5": output.sha256(str(out / "listed.h5"))}
