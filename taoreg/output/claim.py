"""Claiming an output folder: one run at a time writes into it, and a run refused before it
wrote anything leaves nothing behind.

A run claims its output folder (Claim): it makes the folder if it is missing and holds an
exclusive lock on it (flock on `.taoreg.lock`), so that a second run into the same folder
is refused with one line instead of deleting the first one's staging folder.  The command
line claims the folder before any work (taoreg.app.modes.check_output) and holds it to the
process's end; a library caller's Staging claims it while it writes.  A claim knows what it
made: a claim released removes the lock file it created, and without a committed set (a run
refused for bad input, a failed write) the folders it made too, when they are empty, so that
such a run leaves nothing behind; with a committed set it removes the lock whoever made it
(a killed run, an earlier taoreg), so that a finished run leaves its results and no lock.
At the process's end, every claim still held is released that way (atexit).

The lock is examined with lstat and opened with O_NOFOLLOW (and O_CREAT|O_EXCL when it is
made): it must be a regular file with one name; anything else is refused in one line naming
it, and left as it is.  Rank 0 claims; nothing here is collective.
"""
import atexit
import errno
import fcntl
import os
import stat

from ..errors import InputError
from .files import _kind


LOCK = ".taoreg.lock"
_claims = {}  # folder (absolute) -> the Claim this process holds on it


def _subject(folder, label):
    return label or f"the output folder {folder}"


def make_folder(path, label=None):
    """Make the folder path and its missing parents; returns the folders made (outermost
    first, [] when it was there).  InputError naming it (label: how, default "the output
    folder PATH") when it or a parent is a file or a dangling symbolic link, or cannot be
    made."""
    subject = _subject(path, label)
    missing, at = [], os.path.abspath(path)
    while not os.path.isdir(at):
        if os.path.islink(at) and not os.path.exists(at):
            where = subject if at == os.path.abspath(path) else f"{subject}: {at}"
            raise InputError(f"{where} is a symbolic link to {os.readlink(at)}, which does not exist")
        if os.path.lexists(at):
            if at == os.path.abspath(path):
                raise InputError(f"{subject} is a file, not a folder")
            raise InputError(f"{subject}: cannot make or write into it ({at} is not a folder)")
        missing.append(at)
        at = os.path.dirname(at)
    made = []
    for folder in reversed(missing):
        try:
            os.mkdir(folder)
        except FileExistsError:
            if os.path.isdir(folder) and not os.path.islink(folder):
                continue  # made meanwhile by another process: not ours
            _remove_empty(made)
            raise InputError(f"{subject}: cannot make or write into it ({folder} is not a folder)") from None
        except OSError as exc:
            _remove_empty(made)
            raise InputError(f"{subject}: cannot make or write into it ({os.path.dirname(folder)}: "
                             f"{exc.strerror or exc})") from None
        made.append(folder)
    return made


def _remove_empty(folders):
    """Remove these folders (innermost last in the list) where they are empty."""
    for folder in reversed(folders):
        try:
            os.rmdir(folder)
        except OSError:
            return  # not empty (or gone): neither are its parents


class Claim:
    """A process's hold on an output folder: the folder made if it was missing, its lock file
    (never opened through a symbolic link: O_NOFOLLOW, and O_CREAT|O_EXCL when it is made)
    locked with flock.  `made` and `made_lock` are what it created; `committed` is set when
    a set of results went into the folder (Staging.commit)."""

    def __init__(self, folder, label=None):
        self.folder, self.label = folder, label
        self.path = os.path.abspath(folder)
        self.made = make_folder(folder, label)
        self.committed = False
        try:
            self.fd, self.made_lock = self._lock()
        except BaseException:
            _remove_empty(self.made)
            raise

    def _lock(self):
        lock, subject = os.path.join(self.path, LOCK), _subject(self.folder, self.label)
        flags = os.O_RDWR | os.O_NOFOLLOW | os.O_NOCTTY | os.O_NONBLOCK | os.O_CLOEXEC
        for _ in range(10):
            made = True
            try:
                fd = os.open(lock, flags | os.O_CREAT | os.O_EXCL, 0o644)
            except FileExistsError:  # there already (O_EXCL does not follow a symlink either)
                made = False
                try:
                    fd = os.open(lock, flags)
                except FileNotFoundError:
                    continue  # removed meanwhile by the run that made it: again
                except OSError as exc:
                    if exc.errno == errno.ELOOP:
                        raise InputError(f"{subject} holds {LOCK}, which is {_kind(lock)}: taoreg never "
                                         f"follows one; remove it") from None
                    raise InputError(f"{subject}: cannot make or write into it ({lock}: "
                                     f"{exc.strerror or exc})") from None
            except OSError as exc:
                raise InputError(f"{subject}: cannot make or write into it ({lock}: {exc.strerror or exc})") from None
            st = os.fstat(fd)
            if not stat.S_ISREG(st.st_mode):
                os.close(fd)
                raise InputError(f"{subject} holds {LOCK}, which is not a regular file; remove it")
            if st.st_nlink != 1:  # a hard link: the file it is may be anywhere on the disk
                os.close(fd)
                raise InputError(f"{subject} holds {LOCK}, which is a hard link ({st.st_nlink} names): taoreg "
                                 f"writes into its lock; remove it")
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                owner = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
                os.close(fd)
                raise InputError(f"the output folder {self.folder} is in use by another taoreg run"
                                 f"{f' (process {owner})' if owner.isdigit() else ''}; choose another "
                                 f"`output`") from None
            # the run that held it may have removed the name between our open and our lock: a
            # lock on a file no one else opens would be no lock
            try:
                now = os.lstat(lock)
            except FileNotFoundError:
                now = None
            if now is None or (now.st_dev, now.st_ino) != (st.st_dev, st.st_ino):
                os.close(fd)
                continue
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
            return fd, made
        raise InputError(f"cannot lock the output folder {self.folder}: its {LOCK} keeps changing")

    def release(self, keep=None):
        """Unlock, and remove the lock file when the claim made it or the folder got a committed
        set (a finished run leaves none behind, whoever made the lock: a killed run, an earlier
        taoreg; a refused run leaves a lock it found); unless the folder got a committed set,
        also the folders it made, where empty.  keep True keeps both (as a killed run would
        leave them), False removes both.  The lock is removed only while it is the file this
        claim holds locked (the same inode)."""
        if self.fd is None:
            return
        drop_lock = keep is not True and (self.made_lock or self.committed)
        keep = self.committed if keep is None else keep
        if drop_lock:
            lock = os.path.join(self.path, LOCK)
            try:
                st, now = os.fstat(self.fd), os.lstat(lock)
                if (now.st_dev, now.st_ino) == (st.st_dev, st.st_ino):
                    os.remove(lock)  # ours and still locked: a waiter rechecks the name (_lock)
            except OSError:
                pass
        fcntl.flock(self.fd, fcntl.LOCK_UN)
        os.close(self.fd)
        self.fd = None
        if _claims.get(self.path) is self:
            del _claims[self.path]
        if not keep:
            _remove_empty(self.made)


def claim(folder, label=None):
    """(the Claim this process holds on folder, True when it was taken now): a new Claim
    when it holds none.  InputError (naming it, label: how) when the folder cannot be made or
    locked, or another process holds it."""
    held = _claims.get(os.path.abspath(folder))
    if held is not None:
        return held, False
    c = Claim(folder, label)
    _claims[c.path] = c
    return c, True


@atexit.register
def _release_claims():
    """At the process's end: a claim without a committed set removes what it made."""
    for held in list(_claims.values()):
        try:
            held.release()
        except OSError:
            pass
