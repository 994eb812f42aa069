"""Reading tetrahedral meshes of other tools with meshio (gmsh .msh, .vtu, .vtk, .xdmf, .mesh, .med)."""
import importlib
import os

import numpy as np

from ..errors import InputError
from ..quiet import captured_stderr
from .tetmesh import make_mesh

# Region-id arrays tried, in order, when region_key is "auto".
REGION_KEYS = ("gmsh:physical", "region", "regions", "region_id", "label", "labels",
               "medit:ref", "cell_tags", "CellEntityIds", "gmsh:geometrical")


# meshio's readers by file extension.  They are called directly: meshio.read() prints and
# calls sys.exit() when a reader fails, which must not end a run without a clear message.
READERS = {".msh": "gmsh", ".vtu": "vtu", ".vtk": "vtk", ".xdmf": "xdmf", ".xmf": "xdmf",
           ".mesh": "medit", ".med": "med"}


def read_mesh(path, region_key="auto"):
    """Read a tetrahedral mesh file; refuse what cannot be simulated with a one-line reason.

    region_key: the cell-data array with the region id of each tetrahedron ("auto": the
    first of REGION_KEYS present, or the only array)."""
    if not os.path.isfile(path):
        raise InputError(f"mesh file {path} does not exist")
    ext = os.path.splitext(path)[1].lower()
    if ext not in READERS:
        raise InputError(f"mesh file {path}: unknown format '{ext}' (supported: "
                         f"{', '.join(sorted(READERS))})")
    reader = importlib.import_module(f"meshio.{READERS[ext]}")
    try:
        with captured_stderr():  # meshio warns on the console about damaged sections
            raw = reader.read(path)
    except Exception as exc:  # meshio raises many kinds for corrupt or unknown files
        text = str(exc).strip()
        detail = text.splitlines()[0][:120] if text else type(exc).__name__
        raise InputError(f"cannot read mesh file {path}: not a valid {READERS[ext]} file, truncated or "
                         f"corrupt ({detail})") from None
    return mesh_from_meshio(raw, region_key, source=path)


def mesh_from_meshio(raw, region_key="auto", source="mesh"):
    blocks = [(i, c) for i, c in enumerate(raw.cells) if c.type == "tetra"]
    if not blocks:
        kinds = ", ".join(sorted({c.type for c in raw.cells})) or "none"
        hint = " (quadratic tetra10 elements are not supported)" if "tetra10" in kinds else ""
        raise InputError(f"{source}: no tetrahedra in the mesh (cell types: {kinds}){hint}")
    tets = np.concatenate([c.data for _, c in blocks]).astype(np.int64)
    key = _region_key(raw, blocks, region_key, source)
    regions = np.concatenate([np.asarray(raw.cell_data[key][i]).reshape(-1) for i, _ in blocks])
    return make_mesh(raw.points, tets, regions, source=f"{source}")


def _region_key(raw, blocks, region_key, source):
    available = sorted(raw.cell_data)
    if region_key != "auto":
        if region_key not in raw.cell_data:
            raise InputError(f"{source}: no cell-data array '{region_key}' (`region_key`); "
                             f"arrays present: {', '.join(available) or 'none'}")
        return region_key
    for key in REGION_KEYS:
        if key in raw.cell_data:
            return key
    if len(available) == 1:
        return available[0]
    raise InputError(f"{source}: cannot tell which cell-data array holds the region ids; "
                     f"set `region_key` to one of: {', '.join(available) or 'none (no cell data)'}")
