"""Writing results: every file is written under a temporary name and renamed into place,
so a folder never holds a half-written result."""
import json
import os
import shutil
import tempfile

import numpy as np


def make_folder(path):
    os.makedirs(path, exist_ok=True)
    return path


class Staging:
    """A temporary folder inside the output folder; commit() renames every file into place."""

    def __init__(self, folder):
        self.folder = make_folder(folder)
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


def write_xdmf(path, points, tets, point_data=None, cell_data=None):
    """Mesh and fields as XDMF + HDF5 (ParaView).  meshio puts the .h5 next to the .xdmf."""
    import meshio

    mesh = meshio.Mesh(points, [("tetra", tets)],
                       point_data={k: np.asarray(v) for k, v in (point_data or {}).items()},
                       cell_data={k: [np.asarray(v)] for k, v in (cell_data or {}).items()})
    meshio.write(path, mesh, file_format="xdmf")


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
