"""Writing results: every file is written under a temporary name and renamed into place,
so a folder never holds a half-written result, and a run's files are committed as a set.

A run claims its output folder (Claim): it makes the folder if it is missing and holds an
exclusive lock on it (flock on `.taoreg.lock`), so that a second run into the same folder
is refused with one line instead of deleting the first one's staging folder.  The command
line claims the folder before any work (taoreg.app.modes.check_output) and holds it to the
process's end; a library caller's Staging claims it while it writes.  A claim knows what it
made: a claim released without a committed set (a run refused for bad input, a failed
write) removes the lock file it created and the folders it made, when they are empty, so
that such a run leaves nothing behind.  At the process's end, every claim still held is
released that way (atexit).

A set is committed by a journal: the staged names go into `.taoreg-commit.json` (written
atomically) before the renames, and the journal is removed after them; a run killed in
between leaves the journal, and the next Staging of that folder completes the renames first
(roll forward).  summary.json is renamed last and lists the SHA-256 of every other file of
its set (`files`), so a reader can tell the set it belongs to.

Containment: nothing outside the output folder is read, written, moved or deleted because
of what is inside it.  The entries taoreg looks for in the folder are examined with lstat
and opened with O_NOFOLLOW: the lock must be a regular file; the journal is obeyed only
when it is a regular file naming a staging folder of the form Staging makes (`.taoreg-` and
tempfile's letters), a real folder directly inside the output folder, and plain base names
of regular files in it.  Anything else there is refused in one line naming it, and left as
it is (never followed, never deleted: the user removes it).  Stale staging folders are
removed only when they are real folders (a symlink of that name is left).  Messages name a
staged file where it would have been (in the output folder), not in the hidden staging
folder.  Rank 0 writes; nothing here is collective.
"""
import atexit
import errno
import fcntl
import hashlib
import json
import os
import re
import shutil
import stat
import tempfile
from xml.sax.saxutils import escape

import numpy as np

from .errors import InputError


LOCK = ".taoreg.lock"
JOURNAL = ".taoreg-commit.json"
LAST = "summary.json"  # renamed last: its presence and its `files` say the set is complete
STAGING_PREFIX = ".taoreg-"
# the names of Staging's folders: tempfile.mkdtemp(prefix=STAGING_PREFIX)'s (its random
# letters are lower-case letters, digits and "_")
STAGING_NAME = re.compile(r"\.taoreg-[a-z0-9_]{8}\Z")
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
        """Unlock; and unless the folder got a committed set (or keep is True), remove what
        the claim made: its lock file, then the folders it made, where empty."""
        if self.fd is None:
            return
        keep = self.committed if keep is None else keep
        if not keep and self.made_lock:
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


def sha256(path):
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def fsync(path):
    """Flush a file's (or a folder's: its entries) data to disk."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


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
    check_journal found every entry of it in order; the caller holds the folder."""
    plan = check_journal(folder)
    if plan is None:
        return
    tmp, moves = plan
    journal = os.path.join(folder, JOURNAL)
    try:
        if moves:
            _move_all(tmp, folder, moves)
        if os.path.lexists(tmp):
            shutil.rmtree(tmp)  # a real folder (check_journal); rmtree follows no symlink in it
        fsync(folder)
        os.remove(journal)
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
            roll_forward(self.folder)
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


def public_mode():
    """The mode a new file gets under the process's umask (0o644 under the usual 022)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def write_atomically(path, ext, write):
    """Call write(temporary path) in the folder of `path`, then rename into place; the
    temporary name ends with the real extension `ext` (writers pick formats by it)."""
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise InputError(f"cannot write {path}: folder {folder} does not exist")
    stem = os.path.basename(path)[:len(os.path.basename(path)) - len(ext)]
    fd, tmp = tempfile.mkstemp(prefix=f".{stem}.", suffix=".tmp" + ext, dir=folder)
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, public_mode())  # mkstemp makes it private; a result is not
        fsync(tmp)  # on disk before its name is
        os.replace(tmp, path)
    except OSError as exc:
        raise InputError(f"cannot write {path}: {exc.strerror or exc}") from None
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def check_room(path, nbytes):
    """Refuse to start a file of about nbytes that the disk or the process's file size limit
    (ulimit -f) would cut: HDF5, cut short, fails at close in a way that then crashes the
    process at its exit (h5py raises RuntimeError, and the interpreter ends with SIGSEGV)."""
    import resource

    folder = os.path.dirname(os.path.abspath(path))
    staged = STAGING_NAME.match(os.path.basename(folder))
    if staged:  # a Staging: name the file where it will be
        path = os.path.join(os.path.dirname(folder), os.path.basename(path))
    limit = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    if limit != resource.RLIM_INFINITY and nbytes > limit:
        raise InputError(f"cannot write {path}: it needs about {megabytes(nbytes)} and the file size "
                         f"limit (ulimit -f) is {megabytes(limit)}")
    free = shutil.disk_usage(folder).free
    if nbytes > free:
        shown = os.path.dirname(path) if staged else folder
        raise InputError(f"cannot write {path}: it needs about {megabytes(nbytes)} and {shown} has "
                         f"{megabytes(free)} free")


def megabytes(n):
    """n bytes for a message: "1.1 MB", "0.05 MB" (two digits below 1 MB, never "0.0 MB")."""
    mb = n / 2**20
    return f"{mb:.1f} MB" if mb >= 1 else f"{mb:.2g} MB"


def hdf5_bytes(arrays):
    """An upper bound of the size of an HDF5 file of these arrays (their bytes, plus
    HDF5's metadata: a few kB per dataset and a 64 kB margin)."""
    return int(sum(np.asarray(a).nbytes + 4096 for a in arrays) * 1.05) + 2**16


# What the arrays of the result files hold, with their units and directions: the attribute
# `about` of each HDF5 dataset and an Information element of each XDMF attribute.
ABOUT = {
    "mesh/points": "node coordinates, mm, LPS (ITK's physical coordinates)",
    "mesh/tetrahedra": "node indices (0-based) of each tetrahedron, positively oriented",
    "displacement": "u(x), mm: the node x of the moving mesh goes to x + u(x) (moving -> reference)",
    "force": "nodal force, mN (1 kPa on 1 mm^2 is 1 mN)",
    "region": "region label of the tetrahedron (the label image's value)",
    "E": "Young's modulus of the tetrahedron, kPa",
}
UNITS = "lengths mm, moduli kPa, forces mN; coordinates LPS"
QUOTE = {'"': "&quot;"}  # escape()'s entities for an attribute value


def write_result(h5_path, xdmf_path, points, tets, point_data=None, cell_data=None, groups=None,
                 attrs=None, region_names=None):
    """Mesh and fields in one self-describing HDF5 file, and an XDMF file that lets ParaView
    (or meshio) open it: /mesh/{points,tetrahedra}, /point_data/NAME, /cell_data/NAME, plus
    any `groups` {group: {name: array}} and root attributes (and `units`); each dataset
    named in ABOUT says what it holds in its attribute `about` (the XDMF in a comment), and
    region_names {label: name} go to cell_data/region's attribute `names` (JSON) and to the
    XDMF as meshio's field_data."""
    import h5py

    point_data, cell_data = point_data or {}, cell_data or {}
    arrays = [points, tets, *point_data.values(), *cell_data.values(),
              *(v for g in (groups or {}).values() for v in g.values())]
    check_room(h5_path, hdf5_bytes(arrays))
    datasets = {"mesh/points": np.asarray(points, dtype=np.float64), "mesh/tetrahedra": np.asarray(tets, dtype=np.int64)}
    for kind, data in (("point_data", point_data), ("cell_data", cell_data)):
        datasets.update({f"{kind}/{name}": np.asarray(v) for name, v in data.items()})
    for group, data in (groups or {}).items():
        datasets.update({f"{group}/{name}": np.asarray(v) for name, v in data.items()})
    try:
        with h5py.File(h5_path, "w") as h5:
            for name, v in datasets.items():
                h5.create_dataset(name, data=v)
                field = name.split("/", 1)[1] if name.startswith(("point_data/", "cell_data/")) else name
                about = ABOUT.get(field)
                if about:
                    h5[name].attrs["about"] = about
            if region_names and "cell_data/region" in h5:
                h5["cell_data/region"].attrs["names"] = json.dumps({str(k): v for k, v in sorted(region_names.items())})
            h5.attrs["units"] = UNITS
            for k, v in (attrs or {}).items():
                h5.attrs[k] = v
        # read back: every dataset there, of its shape and values (h5py may swallow a write
        # error at close)
        with h5py.File(h5_path, "r") as h5:
            for name, v in datasets.items():
                if name not in h5 or h5[name].shape != v.shape or not _same(h5[name][()], v):
                    raise OSError(f"{name} does not read back")
    except (OSError, RuntimeError) as exc:
        raise InputError(f"cannot write {h5_path}: {str(exc).splitlines()[0] if str(exc) else 'write failed'}") from None
    _write_xdmf(xdmf_path, os.path.basename(h5_path), len(points), len(tets), point_data, cell_data, region_names)


def _same(a, b):
    """Equal arrays, NaN equal to NaN in floating-point ones."""
    return np.array_equal(a, b, equal_nan=np.issubdtype(np.asarray(b).dtype, np.floating))


def _dataitem(h5name, path, array, n):
    a = np.asarray(array)
    kind = "Float" if np.issubdtype(a.dtype, np.floating) else "Int"
    dims = f"{n}" if a.ndim == 1 else f"{n} {a.shape[1]}"
    return (f'<DataItem Dimensions="{dims}" NumberType="{kind}" Precision="{a.dtype.itemsize}" '
            f'Format="HDF">{h5name}:{path}</DataItem>')


def _comment(text):
    return text.replace("--", "- -")  # "--" may not appear in an XML comment


def _names_information(names):
    """The region names as meshio's field_data (name -> [label, dimension 3]), which meshio
    reads from the Grid's Information element; VTK's reader skips it."""
    if not names:
        return []
    keys, seen = {}, set()
    for l, n in sorted(names.items()):
        # XML has no control characters, and meshio keeps one label per name
        key = "".join(c if c.isprintable() else "?" for c in str(n))
        key = key if key not in seen else f"{key} ({int(l)})"
        seen.add(key)
        keys[l] = key
    maps = "".join(f'<map key="{escape(k, QUOTE)}" dim="3">{int(l)}</map>' for l, k in keys.items())
    return [f'<Information Name="Information" Value="{len(names)}"><![CDATA[<main>{maps}</main>]]></Information>']


def _write_xdmf(path, h5name, n_points, n_cells, point_data, cell_data, region_names=None):
    lines = ['<?xml version="1.0"?>', '<Xdmf Version="3.0"><Domain><Grid Name="taoreg" GridType="Uniform">',
             f"<!-- taoreg: {_comment(UNITS)} -->", *_names_information(region_names),
             f'<Topology TopologyType="Tetrahedron" NumberOfElements="{n_cells}">',
             _dataitem(h5name, "/mesh/tetrahedra", np.zeros((1, 4), dtype=np.int64), n_cells),
             "</Topology>", '<Geometry GeometryType="XYZ">',
             _dataitem(h5name, "/mesh/points", np.zeros((1, 3)), n_points), "</Geometry>"]
    for center, data, n, group in (("Node", point_data, n_points, "point_data"),
                                   ("Cell", cell_data, n_cells, "cell_data")):
        for name, v in data.items():
            a = np.asarray(v)
            kind = "Vector" if a.ndim == 2 and a.shape[1] == 3 else "Scalar"
            # what it holds as a comment: meshio refuses any element in an Attribute but its DataItem
            about = [f"<!-- {name}: {_comment(ABOUT[name])} -->"] if name in ABOUT else []
            lines += [*about, f'<Attribute Name="{name}" AttributeType="{kind}" Center="{center}">',
                      _dataitem(h5name, f"/{group}/{name}", a, n), "</Attribute>"]
    lines.append("</Grid></Domain></Xdmf>")
    with open(path, "w", encoding="utf-8") as fh:
        fh.write("\n".join(lines) + "\n")


def write_stl(path, vertices, triangles):
    """A triangle surface as binary STL (meshio; into a staging folder)."""
    import meshio

    meshio.Mesh(np.asarray(vertices, dtype=np.float64), [("triangle", np.asarray(triangles))]).write(
        path, file_format="stl", binary=True)


LOG = "taoreg.log"


def write_log(staging, console):
    """taoreg.log into a staging folder: console(), the run's console so far (nothing when
    console is None)."""
    if console is not None:
        with open(staging.path(LOG), "w", encoding="utf-8", errors="replace") as fh:
            fh.write(console() or "")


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
