"""Writing results: every file is written under a temporary name and renamed into place,
so a folder never holds a half-written result."""
import json
import os
import shutil
import tempfile

import numpy as np

from .errors import InputError


def make_folder(path):
    os.makedirs(path, exist_ok=True)
    return path


class Staging:
    """A temporary folder inside the output folder; commit() renames every file into place."""

    def __init__(self, folder):
        self.folder = make_folder(folder)
        for stale in os.listdir(self.folder):  # left by a run killed while writing
            if stale.startswith(".taoreg-"):
                shutil.rmtree(os.path.join(self.folder, stale), ignore_errors=True)
        self.tmp = tempfile.mkdtemp(prefix=".taoreg-", dir=self.folder)

    def path(self, name):
        return os.path.join(self.tmp, name)

    def commit(self):
        for name in sorted(os.listdir(self.tmp)):
            os.replace(os.path.join(self.tmp, name), os.path.join(self.folder, name))
        os.rmdir(self.tmp)

    def abort(self):
        shutil.rmtree(self.tmp, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, kind, exc, tb):
        if kind is None:
            self.commit()
        else:
            self.abort()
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
        os.replace(tmp, path)
    except OSError as exc:
        raise InputError(f"cannot write {path}: {exc.strerror or exc}") from None
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def write_result(h5_path, xdmf_path, points, tets, point_data=None, cell_data=None, groups=None,
                 attrs=None):
    """Mesh and fields in one self-describing HDF5 file, and an XDMF file that lets ParaView
    (or meshio) open it: /mesh/{points,tetrahedra}, /point_data/NAME, /cell_data/NAME, plus
    any `groups` {group: {name: array}} and root attributes."""
    import h5py

    point_data, cell_data = point_data or {}, cell_data or {}
    with h5py.File(h5_path, "w") as h5:
        h5.create_dataset("mesh/points", data=np.asarray(points, dtype=np.float64))
        h5.create_dataset("mesh/tetrahedra", data=np.asarray(tets, dtype=np.int64))
        for kind, data in (("point_data", point_data), ("cell_data", cell_data)):
            for name, v in data.items():
                h5.create_dataset(f"{kind}/{name}", data=np.asarray(v))
        for group, data in (groups or {}).items():
            for name, v in data.items():
                h5.create_dataset(f"{group}/{name}", data=np.asarray(v))
        for k, v in (attrs or {}).items():
            h5.attrs[k] = v
    _write_xdmf(xdmf_path, os.path.basename(h5_path), len(points), len(tets), point_data, cell_data)


def _dataitem(h5name, path, array, n):
    a = np.asarray(array)
    kind = "Float" if np.issubdtype(a.dtype, np.floating) else "Int"
    dims = f"{n}" if a.ndim == 1 else f"{n} {a.shape[1]}"
    return (f'<DataItem Dimensions="{dims}" NumberType="{kind}" Precision="{a.dtype.itemsize}" '
            f'Format="HDF">{h5name}:{path}</DataItem>')


def _write_xdmf(path, h5name, n_points, n_cells, point_data, cell_data):
    lines = ['<?xml version="1.0"?>', '<Xdmf Version="3.0"><Domain><Grid Name="taoreg" GridType="Uniform">',
             f'<Topology TopologyType="Tetrahedron" NumberOfElements="{n_cells}">',
             _dataitem(h5name, "/mesh/tetrahedra", np.zeros((1, 4), dtype=np.int64), n_cells),
             "</Topology>", '<Geometry GeometryType="XYZ">',
             _dataitem(h5name, "/mesh/points", np.zeros((1, 3)), n_points), "</Geometry>"]
    for center, data, n, group in (("Node", point_data, n_points, "point_data"),
                                   ("Cell", cell_data, n_cells, "cell_data")):
        for name, v in data.items():
            a = np.asarray(v)
            kind = "Vector" if a.ndim == 2 and a.shape[1] == 3 else "Scalar"
            lines += [f'<Attribute Name="{name}" AttributeType="{kind}" Center="{center}">',
                      _dataitem(h5name, f"/{group}/{name}", a, n), "</Attribute>"]
    lines.append("</Grid></Domain></Xdmf>")
    with open(path, "w") as fh:
        fh.write("\n".join(lines) + "\n")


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
