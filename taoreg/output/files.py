"""Writing one file safely: under a temporary name in its folder, flushed to disk, then
renamed into place (write_atomically), so that a folder never holds a half-written file; and
the small tools of the output package's other modules (SHA-256, fsync, JSON, an entry
examined with lstat: never followed).  Rank 0 writes; nothing here is collective."""
import hashlib
import json
import os
import stat
import tempfile

import numpy as np

from ..errors import InputError


def sha256(path):
    with open(path, "rb") as fh:
        return _digest(fh)


def _digest(fh):
    h = hashlib.sha256()
    for block in iter(lambda: fh.read(1 << 20), b""):
        h.update(block)
    return h.hexdigest()


def regular_sha256(path):
    """The SHA-256 of path when it is a regular file with one name; None when it is anything
    else (absent, a symbolic link, a hard link, a folder, a FIFO): examined with lstat, opened
    with O_NOFOLLOW and examined again on the descriptor, so that nothing a name planted in
    the output folder leads to outside it is read."""
    def plain(st):
        return stat.S_ISREG(st.st_mode) and st.st_nlink == 1

    try:
        if not plain(os.lstat(path)):
            return None
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_NOCTTY | os.O_CLOEXEC)
    except OSError:
        return None
    with os.fdopen(fd, "rb") as fh:
        return _digest(fh) if plain(os.fstat(fd)) else None


def fsync(path):
    """Flush a file's (or a folder's: its entries) data to disk."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _is_regular(path):
    """True when path is a regular file (not followed: a symlink is not); False when absent."""
    try:
        return stat.S_ISREG(os.lstat(path).st_mode)
    except FileNotFoundError:
        return False


def _kind(path):
    """What an entry is, for messages: 'a symbolic link to X', 'a folder', ..."""
    st = os.lstat(path)
    if stat.S_ISLNK(st.st_mode):
        return f"a symbolic link (to {os.readlink(path)})"
    if stat.S_ISDIR(st.st_mode):
        return "a folder"
    return "not a regular file"


def public_mode():
    """The mode a new file gets under the process's umask (0o644 under the usual 022)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def temporary_for(path, ext=""):
    """A new empty file in the folder of `path`, to be written and then renamed to it
    (put_in_place): made by mkstemp (O_EXCL: nothing planted under its name, a symlink say,
    is written through) and private; named .STEM.XXXXXXXX.tmpEXT, ending with the real
    extension `ext` (writers pick formats by it)."""
    folder = os.path.dirname(os.path.abspath(path))
    stem = os.path.basename(path)[:len(os.path.basename(path)) - len(ext)]
    fd, tmp = tempfile.mkstemp(prefix=f".{stem}.", suffix=".tmp" + ext, dir=folder)
    os.close(fd)
    return tmp


def put_in_place(tmp, path, public=True):
    """The written temporary file tmp (temporary_for's) renamed to path, on disk before its
    name is; made public (public_mode) first, unless public is False."""
    if public:
        os.chmod(tmp, public_mode())  # mkstemp makes it private; a result is not
    fsync(tmp)  # on disk before its name is
    os.replace(tmp, path)


def write_atomically(path, ext, write):
    """Call write(temporary path) in the folder of `path`, then rename into place; the
    temporary name ends with the real extension `ext` (writers pick formats by it)."""
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise InputError(f"cannot write {path}: folder {folder} does not exist")
    tmp = temporary_for(path, ext)
    try:
        write(tmp)
        put_in_place(tmp, path)
    except OSError as exc:
        raise InputError(f"cannot write {path}: {exc.strerror or exc}") from None
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def write_json(path, data):
    with open(path, "w") as fh:
        json.dump(data, fh, indent=2, sort_keys=False, default=_jsonable)
        fh.write("\n")


def _jsonable(x):
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.floating):
        return float(x)
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON serializable: {type(x)}")
