"""Staged writes, committed as a set through a journal.

A run's files are written into a staging folder inside the output folder (Staging), and
commit() renames them into place as one set.  A set is committed by a journal: the staged
names go into `.taoreg-commit.json` (written atomically) before the renames, and the journal
is removed after them; a run killed in between leaves the journal, and the next Staging of
that folder completes the renames first (roll forward).  summary.json is renamed last and
lists the SHA-256 of every other file of its set (`files`), so a reader can tell the set it
belongs to.

Containment: the journal is obeyed only when it is a regular file (examined with lstat,
opened with O_NOFOLLOW) naming a staging folder of the form Staging makes (`.taoreg-` and
tempfile's letters), a real folder directly inside the output folder, and plain base names
of regular files in it; the files are moved through descriptors of both folders, opened
without following a link.  Anything else there is refused in one line naming it, and left
as it is (never followed, never deleted: the user removes it).  Stale staging folders are
removed only when they are real folders (a symlink of that name is left).  Messages name a
staged file where it would have been (in the output folder), not in the hidden staging
folder.  Rank 0 writes; nothing here is collective.
"""
import errno
import json
import os
import re
import shutil
import stat
import tempfile

from ..errors import InputError
from .claim import LOCK, claim
from .files import _is_regular, _kind, fsync, sha256, write_atomically, write_json


JOURNAL = ".taoreg-commit.json"
LAST = "summary.json"  # renamed last: its presence and its `files` say the set is complete
STAGING_PREFIX = ".taoreg-"
# the names of Staging's folders: tempfile.mkdtemp(prefix=STAGING_PREFIX)'s (its random
# letters are lower-case letters, digits and "_")
STAGING_NAME = re.compile(r"\.taoreg-[a-z0-9_]{8}\Z")


def plain_name(name):
    """True for a base name of a file in a folder: a non-empty string with no "/" and no NUL,
    neither "." nor ".."."""
    return isinstance(name, str) and name not in ("", ".", "..") and "/" not in name and "\0" not in name


def _journal(folder):
    """The staging folder's name and the file names of the journal in folder (None when there
    is none), refused in one line when it is not one Staging.commit wrote: not a regular file,
    not JSON, a staging entry that is not a Staging folder's name, a name that is not a plain
    base name."""
    journal = os.path.join(folder, JOURNAL)
    if not os.path.lexists(journal):
        return None

    def refuse(why):
        return InputError(f"{journal} is not a commit journal of taoreg's ({why}); taoreg leaves it as it is "
                          f"and writes nothing into {folder} until you remove it")

    if not _is_regular(journal):
        raise refuse(f"it is {_kind(journal)}")
    try:
        fd = os.open(journal, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC)
        with os.fdopen(fd, "rb") as fh:
            entry = json.loads(fh.read(1 << 20).decode("utf-8"))
    except OSError as exc:
        raise refuse(f"unreadable: {exc.strerror or exc}") from None
    except ValueError:
        raise refuse("not JSON") from None
    if not isinstance(entry, dict) or set(entry) != {"staging", "files"} or not isinstance(entry["files"], list):
        raise refuse('not {"staging": ..., "files": [...]}')
    staging, names = entry["staging"], entry["files"]
    if not isinstance(staging, str) or not STAGING_NAME.match(staging):
        raise refuse(f"its staging entry {staging!r} is not the name of a staging folder ({STAGING_PREFIX}...)")
    bad = [n for n in names if not plain_name(n) or n in (LOCK, JOURNAL)]
    if bad:
        raise refuse(f"{bad[0]!r} is not the name of a file of a result set")
    return staging, names


def check_journal(folder):
    """What roll_forward would do in folder: None (no journal), or (the staging folder, the
    names to move from it); InputError naming the journal when anything in it or what it
    names is not what Staging.commit leaves (see _journal and the module's docstring): the
    staging folder must be a real folder in `folder` (or gone: the killed run had moved
    everything), each staged name there a regular file (or gone: moved already)."""
    found = _journal(folder)
    if found is None:
        return None
    staging, names = found
    journal, tmp = os.path.join(folder, JOURNAL), os.path.join(folder, staging)
    moves = []
    if os.path.lexists(tmp):
        if not stat.S_ISDIR(os.lstat(tmp).st_mode):
            raise InputError(f"{journal} names the staging folder {tmp}, which is {_kind(tmp)}: taoreg does not "
                             f"follow it; remove the journal to write into {folder}")
        for name in names:
            src = os.path.join(tmp, name)
            if not os.path.lexists(src):
                continue  # moved before the run was killed
            if not _is_regular(src):
                raise InputError(f"{journal} names {src}, which is {_kind(src)}: taoreg does not move it; remove "
                                 f"the journal to write into {folder}")
            moves.append(name)
    return tmp, moves


def roll_forward(folder):
    """Complete a commit that a killed run left half done (its journal is there), once
    check_journal found every entry of it in order; the caller holds the folder.  True when
    it completed one (the folder holds a committed set)."""
    plan = check_journal(folder)
    if plan is None:
        return False
    tmp, moves = plan
    journal = os.path.join(folder, JOURNAL)
    try:
        if moves:
            _move_all(tmp, folder, moves)
        if os.path.lexists(tmp):
            shutil.rmtree(tmp)  # a real folder (check_journal); rmtree follows no symlink in it
        fsync(folder)
        os.remove(journal)
        return True
    except OSError as exc:
        raise InputError(f"cannot complete the commit that {journal} records: {exc.strerror or exc}"
                         f"{f' ({exc.filename})' if exc.filename else ''}") from None


def _move_all(source, folder, names):
    """Move the regular files `names` of the folder source into folder, through descriptors
    of both folders opened without following a link, so that neither can be swapped for one
    between check_journal's look and the moves."""
    flags = os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC
    src, dst = os.open(source, flags), os.open(folder, flags)
    try:
        for name in names:
            if not stat.S_ISREG(os.lstat(name, dir_fd=src).st_mode):
                raise OSError(errno.EINVAL, "not a regular file", os.path.join(source, name))
            os.replace(name, name, src_dir_fd=src, dst_dir_fd=dst)
    finally:
        os.close(src)
        os.close(dst)


def remove_stale_staging(folder):
    """Remove the staging folders a run killed while writing left (the caller holds the
    folder): real folders of a Staging's name only; a symlink or a file of that name is left."""
    for name in os.listdir(folder):
        path = os.path.join(folder, name)
        if STAGING_NAME.match(name) and stat.S_ISDIR(os.lstat(path).st_mode):
            shutil.rmtree(path, ignore_errors=True)


class Staging:
    """A temporary folder inside the output folder; commit() renames every file into place,
    as one set (see the module's docstring)."""

    def __init__(self, folder):
        self.folder = folder
        # a command-line run holds the folder from its start to its end; a library caller's
        # Staging claims it while it writes
        self.claim, self._release = claim(folder)
        self.journaled = False
        try:
            if roll_forward(self.folder):
                self.claim.committed = True  # a set went in: the run that ends now removes the lock
            remove_stale_staging(self.folder)  # left by a run killed while writing (we hold the lock)
            self.tmp = tempfile.mkdtemp(prefix=STAGING_PREFIX, dir=self.folder)
        except OSError as exc:
            self._unlock()
            raise InputError(f"cannot write the results into {self.folder}: {exc.strerror or exc}") from None
        except BaseException:
            self._unlock()
            raise

    def path(self, name):
        return os.path.join(self.tmp, name)

    def shown(self, text):
        """text with the staged files named where they will be (in the output folder)."""
        return text.replace(self.tmp + os.sep, os.path.join(self.folder, ""))

    def manifest(self):
        """{name: SHA-256} of the files staged so far (for summary.json's `files`)."""
        return {name: sha256(self.path(name)) for name in sorted(os.listdir(self.tmp))}

    def commit(self):
        names = sorted(os.listdir(self.tmp), key=lambda n: (n == LAST, n))
        for name in names:  # before the journal: once it is written, the set goes in whole
            dest = os.path.join(self.folder, name)
            if os.path.lexists(dest) and stat.S_ISDIR(os.lstat(dest).st_mode):
                raise InputError(f"{self.folder} holds a folder {name} where a result goes; remove it")
        for name in names:
            fsync(self.path(name))
        write_atomically(os.path.join(self.folder, JOURNAL), ".json",
                         lambda tmp: write_json(tmp, {"staging": os.path.basename(self.tmp), "files": names}))
        self.journaled = True
        for name in names:
            os.replace(self.path(name), os.path.join(self.folder, name))
        self.claim.committed = True
        os.rmdir(self.tmp)
        fsync(self.folder)
        os.remove(os.path.join(self.folder, JOURNAL))
        self._unlock()

    def abort(self):
        """Drop the staged files, unless the journal names them: then the next Staging of the
        folder completes the commit (roll_forward)."""
        if not self.journaled:
            shutil.rmtree(self.tmp, ignore_errors=True)
        self._unlock()

    def _unlock(self):
        if self._release:
            self.claim.release()

    def __enter__(self):
        return self

    def __exit__(self, kind, exc, tb):
        if kind is None:
            try:
                self.commit()
            except (OSError, InputError) as err:
                self.abort()
                raise self._error(err) from None
            return False
        self.abort()
        if isinstance(exc, (OSError, InputError)):
            raise self._error(exc) from None
        return False

    def _error(self, exc):
        """The InputError to raise for exc: an OSError (a writer met a full disk, a quota, a
        file size limit) said on one line; a staged file named where it would have been."""
        if isinstance(exc, OSError):
            return InputError(f"cannot write the results into {self.folder}: {exc.strerror or exc}")
        if self.tmp + os.sep not in exc.marked:
            return exc
        return type(exc)(self.shown(exc.marked), collective=exc.collective)

