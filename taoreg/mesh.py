"""Tetrahedral meshes: reading with meshio, validation, orientation, boundary faces.

A TetMesh is plain arrays in mm: points (n, 3), tets (m, 4) with positive volume,
regions (m,) integer region ids, and node_ids (n,) the index of each node in the file
it was read from (unreferenced nodes of the file are dropped).
"""
import os
from dataclasses import dataclass, field

import numpy as np

from .errors import InputError
from .quiet import captured_stderr

# Region-id arrays tried, in order, when -taoreg_region_key is auto.
REGION_KEYS = ("gmsh:physical", "region", "regions", "region_id", "label", "labels",
               "medit:ref", "cell_tags", "CellEntityIds", "gmsh:geometrical")

# |6V| / Lmax^3 below this is a zero-volume (degenerate) tetrahedron; a regular one has 0.118.
DEGENERATE = 1e-8


@dataclass
class TetMesh:
    points: np.ndarray
    tets: np.ndarray
    regions: np.ndarray
    node_ids: np.ndarray = None
    source: str = "mesh"
    notes: list = field(default_factory=list)

    @property
    def labels(self):
        return np.unique(self.regions)


def signed_volumes(points, tets):
    """Signed volume of each tetrahedron (positive when nodes 1,2,3 turn right-handed about node 0)."""
    x = points[tets]
    d = x[:, 1:] - x[:, :1]
    return np.einsum("ij,ij->i", d[:, 0], np.cross(d[:, 1], d[:, 2])) / 6.0


def max_edge_lengths(points, tets):
    x = points[tets]
    pairs = ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))
    return np.max([np.linalg.norm(x[:, a] - x[:, b], axis=1) for a, b in pairs], axis=0)


# meshio's readers by file extension.  They are called directly: meshio.read() prints and
# calls sys.exit() when a reader fails, which must not end a run without a clear message.
READERS = {".msh": "gmsh", ".vtu": "vtu", ".vtk": "vtk", ".xdmf": "xdmf", ".xmf": "xdmf",
           ".mesh": "medit", ".med": "med"}


def read_mesh(path, region_key="auto"):
    """Read a tetrahedral mesh file; refuse what cannot be simulated with a one-line reason."""
    import importlib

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
            raise InputError(f"{source}: no cell-data array '{region_key}' (-taoreg_region_key); "
                             f"arrays present: {', '.join(available) or 'none'}")
        return region_key
    for key in REGION_KEYS:
        if key in raw.cell_data:
            return key
    if len(available) == 1:
        return available[0]
    raise InputError(f"{source}: cannot tell which cell-data array holds the region ids; "
                     f"set -taoreg_region_key to one of: {', '.join(available) or 'none (no cell data)'}")


def make_mesh(points, tets, regions, source="mesh"):
    """Validate arrays into a TetMesh: finite mm coordinates, positive volumes, integer regions."""
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] not in (2, 3):
        raise InputError(f"{source}: node coordinates must be 3-D (got shape {points.shape})")
    if points.shape[1] == 2:
        raise InputError(f"{source}: the mesh is 2-D; taoreg needs a 3-D tetrahedral mesh")
    tets = np.asarray(tets, dtype=np.int64)
    regions = np.asarray(regions)
    if len(regions) != len(tets):
        raise InputError(f"{source}: {len(regions)} region ids for {len(tets)} tetrahedra")
    if len(tets) == 0:
        raise InputError(f"{source}: no tetrahedra in the mesh")
    if tets.min() < 0 or tets.max() >= len(points):
        raise InputError(f"{source}: tetrahedra refer to nodes that do not exist")
    if not np.issubdtype(regions.dtype, np.integer):
        r = regions.astype(np.float64)
        if not np.all(np.isfinite(r)) or np.any(r != np.round(r)):
            raise InputError(f"{source}: region ids must be integers")
        regions = r
    regions = regions.astype(np.int32)

    used = np.zeros(len(points), dtype=bool)
    used[tets.ravel()] = True
    notes = []
    node_ids = np.flatnonzero(used)
    if len(node_ids) < len(points):
        notes.append(f"dropped {len(points) - len(node_ids)} nodes that no tetrahedron uses")
        renum = np.full(len(points), -1, dtype=np.int64)
        renum[node_ids] = np.arange(len(node_ids))
        tets = renum[tets]
        points = points[node_ids]
    bad = ~np.all(np.isfinite(points), axis=1)
    if bad.any():
        raise InputError(f"{source}: {int(bad.sum())} nodes have non-finite coordinates "
                         f"(first: node {int(node_ids[np.argmax(bad)])})")

    vol = signed_volumes(points, tets)
    lmax = max_edge_lengths(points, tets)
    quality = np.abs(6.0 * vol) / np.maximum(lmax, np.finfo(float).tiny) ** 3
    degenerate = quality < DEGENERATE
    if degenerate.any():
        worst = int(np.argmin(quality))
        raise InputError(f"{source}: {int(degenerate.sum())} degenerate (zero-volume) tetrahedra; "
                         f"worst: tetrahedron {worst} with volume {abs(vol[worst]):.3g} mm^3 "
                         f"and longest edge {lmax[worst]:.3g} mm")
    flipped = vol < 0
    if flipped.any():
        tets = tets.copy()
        tets[flipped] = tets[flipped][:, [0, 2, 1, 3]]
        notes.append(f"reoriented {int(flipped.sum())} tetrahedra with reversed node order")
    return TetMesh(points, tets, regions, node_ids, source, notes)


# Faces of a tetrahedron (a, b, c) ordered so that their normal points out of it.
TET_FACES = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]])


def boundary_faces(tets, regions):
    """Faces on region boundaries: between two regions, or between a region and the outside.

    Returns (faces (k, 3) oriented out of `inner`, inner (k,) region id, outer (k,) region id
    or -1 for the outside of the mesh).  An interface face appears twice, once per side.
    """
    m = len(tets)
    faces = tets[:, TET_FACES].reshape(-1, 3)
    owner = np.repeat(np.arange(m), 4)
    key = np.sort(faces, axis=1)
    order = np.lexsort(key.T[::-1])
    ks = key[order]
    same_next = np.all(ks[1:] == ks[:-1], axis=1)
    partner = np.full(len(faces), -1, dtype=np.int64)
    i = np.flatnonzero(same_next)
    partner[order[i]] = order[i + 1]
    partner[order[i + 1]] = order[i]
    inner = regions[owner]
    outer = np.where(partner >= 0, regions[owner[np.maximum(partner, 0)]], -1)
    keep = (partner < 0) | (inner != outer)
    return faces[keep], inner[keep], outer[keep]


def face_area_normals(points, faces):
    """Area-weighted normals (k, 3): |n| is the face area."""
    x = points[faces]
    return 0.5 * np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0])
