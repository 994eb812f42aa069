"""Writing results: every file is written under a temporary name and renamed into place,
so a folder never holds a half-written result, and a run's files are committed as a set.

A run holds an exclusive lock on its output folder (flock on `.taoreg.lock`) from its
first write to its end, so that a second run into the same folder is refused with one line
instead of deleting the first one's staging folder.  A set is committed by a journal: the
staged names go into `.taoreg-commit.json` (written atomically) before the renames, and
the journal is removed after them; a run killed in between leaves the journal, and the
next Staging of that folder completes the renames first (roll forward).  summary.json is
renamed last and lists the SHA-256 of every other file of its set (`files`), so a reader
can tell the set it belongs to.  Rank 0 writes; nothing here is collective.
"""
import fcntl
import hashlib
import json
import os
import shutil
import tempfile
from xml.sax.saxutils import escape

import numpy as np

from .errors import InputError


def make_folder(path):
    os.makedirs(path, exist_ok=True)
    return path


LOCK = ".taoreg.lock"
JOURNAL = ".taoreg-commit.json"
LAST = "summary.json"  # renamed last: its presence and its `files` say the set is complete
_locks = {}  # folder (absolute) -> the open lock file this process holds


def lock_folder(folder, create=True):
    """Hold an exclusive lock on folder (flock on its .taoreg.lock; create=False: only when a
    run has made that file before) until unlock_folder or the process's end; True when it
    was taken now.  InputError when another process holds it."""
    path = os.path.abspath(folder)
    if path in _locks:
        return False
    lock = os.path.join(path, LOCK)
    if not create and not os.path.exists(lock):
        return False
    try:
        fh = open(lock, "a+")
    except OSError as exc:
        raise InputError(f"cannot write into the output folder {folder}: {exc.strerror or exc}") from None
    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        fh.seek(0)
        owner = fh.read().strip()
        fh.close()
        raise InputError(f"the output folder {folder} is in use by another taoreg run"
                         f"{f' (process {owner})' if owner else ''}; choose another `output`") from None
    fh.seek(0)
    fh.truncate()
    fh.write(f"{os.getpid()}\n")
    fh.flush()
    _locks[path] = fh
    return True


def unlock_folder(folder):
    """Release the lock lock_folder took (the file stays: removing it would race a waiter)."""
    fh = _locks.pop(os.path.abspath(folder), None)
    if fh is not None:
        fcntl.flock(fh, fcntl.LOCK_UN)
        fh.close()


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


def roll_forward(folder):
    """Complete a commit that a killed run left half done (its journal is there)."""
    journal = os.path.join(folder, JOURNAL)
    if not os.path.exists(journal):
        return
    try:
        with open(journal) as fh:
            entry = json.load(fh)
        tmp = os.path.join(folder, os.path.basename(entry["staging"]))
        names = [os.path.basename(n) for n in entry["files"]]
    except (OSError, ValueError, KeyError, TypeError):
        os.remove(journal)  # written atomically, so never torn; unreadable means not ours
        return
    for name in names:
        if os.path.exists(os.path.join(tmp, name)):
            os.replace(os.path.join(tmp, name), os.path.join(folder, name))
    shutil.rmtree(tmp, ignore_errors=True)
    fsync(folder)
    os.remove(journal)


class Staging:
    """A temporary folder inside the output folder; commit() renames every file into place,
    as one set (see the module's docstring)."""

    def __init__(self, folder):
        self.folder = make_folder(folder)
        # a command-line run holds the lock from its start to its end; a library caller's
        # Staging holds it while it writes
        self._release = lock_folder(self.folder)
        roll_forward(self.folder)
        for stale in os.listdir(self.folder):  # left by a run killed while writing (we hold the lock)
            if stale.startswith(".taoreg-") and os.path.isdir(os.path.join(self.folder, stale)):
                shutil.rmtree(os.path.join(self.folder, stale), ignore_errors=True)
        self.tmp = tempfile.mkdtemp(prefix=".taoreg-", dir=self.folder)

    def path(self, name):
        return os.path.join(self.tmp, name)

    def manifest(self):
        """{name: SHA-256} of the files staged so far (for summary.json's `files`)."""
        return {name: sha256(self.path(name)) for name in sorted(os.listdir(self.tmp))}

    def commit(self):
        names = sorted(os.listdir(self.tmp), key=lambda n: (n == LAST, n))
        for name in names:
            fsync(self.path(name))
        write_atomically(os.path.join(self.folder, JOURNAL), ".json",
                         lambda tmp: write_json(tmp, {"staging": os.path.basename(self.tmp), "files": names}))
        for name in names:
            os.replace(self.path(name), os.path.join(self.folder, name))
        os.rmdir(self.tmp)
        fsync(self.folder)
        os.remove(os.path.join(self.folder, JOURNAL))
        self._unlock()

    def abort(self):
        shutil.rmtree(self.tmp, ignore_errors=True)
        self._unlock()

    def _unlock(self):
        if self._release:
            unlock_folder(self.folder)

    def __enter__(self):
        return self

    def __exit__(self, kind, exc, tb):
        if kind is None:
            try:
                self.commit()
            except OSError as err:
                self.abort()
                raise InputError(f"cannot write the results into {self.folder}: {err.strerror or err}") from None
            return False
        self.abort()
        if isinstance(exc, OSError):  # a writer met a full disk, a quota, a file size limit
            raise InputError(f"cannot write the results into {self.folder}: {exc.strerror or exc}") from None
        return False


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
    if os.path.basename(folder).startswith(".taoreg-"):  # a Staging: name the file where it will be
        path = os.path.join(os.path.dirname(folder), os.path.basename(path))
    limit = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    if limit != resource.RLIM_INFINITY and nbytes > limit:
        raise InputError(f"cannot write {path}: it needs about {nbytes / 2**20:.1f} MB and the file size "
                         f"limit (ulimit -f) is {limit / 2**20:.1f} MB")
    free = shutil.disk_usage(folder).free
    if nbytes > free:
        raise InputError(f"cannot write {path}: it needs about {nbytes / 2**20:.1f} MB and {folder} has "
                         f"{free / 2**20:.1f} MB free")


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
