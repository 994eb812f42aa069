"""Tetrahedral meshes as plain arrays: validation, orientation, boundary faces.

A TetMesh is plain arrays in mm: points (n, 3), tets (m, 4) with positive volume,
regions (m,) integer region ids, and node_ids (n,) the index of each node in the file
it was read from (unreferenced nodes of the file are dropped).
"""
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError

# |6V| / Lmax^3 below this is a zero-volume (degenerate) tetrahedron; a regular one has 0.118.
DEGENERATE = 1e-8


@dataclass
class TetMesh:
    """A tetrahedral mesh on one process: points (n, 3) in mm, tets (m, 4) positively
    oriented, regions (m,) integer ids, node_ids (n,) each node's index in the file it came
    from, source (for messages), notes (what reading it changed)."""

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
    if len(regions) and (regions.min() < np.iinfo(np.int32).min or regions.max() > np.iinfo(np.int32).max):
        big = regions.max() if regions.max() > np.iinfo(np.int32).max else regions.min()
        raise InputError(f"{source}: region id {int(big)} is beyond 32-bit integers")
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
