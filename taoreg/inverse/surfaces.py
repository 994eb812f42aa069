"""Organ surfaces: the moving ones from the mesh, the reference ones from triangle-surface files.

S_m of an organ is the set of mesh faces on its boundary (against another region or the
outside); its nodes are the organ's surface nodes.  A node on the interface of two organs
belongs to both.  Reference surfaces are closed triangle surfaces read with meshio.
"""
import os
from dataclasses import dataclass

import numpy as np
from scipy import sparse

from ..errors import InputError
from ..mesh.tetmesh import boundary_faces, face_area_normals

# How a surface node is weighted in the misfit: 1 (the seed), or its share of the organ's area.
WEIGHTS = ("unit", "area")


@dataclass
class Surface:
    """A closed triangle surface in mm (a reference organ surface)."""

    vertices: np.ndarray  # (n, 3) mm
    triangles: np.ndarray  # (k, 3)
    source: str = "surface"

    @property
    def area(self):
        return float(np.linalg.norm(face_area_normals(self.vertices, self.triangles), axis=1).sum())


def vertex_adjacency(n, triangles):
    """Sparse (n, n) 0/1 matrix of the surface's edges."""
    e = triangles[:, [[0, 1], [1, 2], [2, 0]]].reshape(-1, 2)
    a = sparse.coo_matrix((np.ones(2 * len(e)), (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])),
                          shape=(n, n)).tocsr()
    a.data[:] = 1.0  # each edge is in two triangles: count it once
    return a


def organ_faces(mesh, label):
    """Boundary faces of one region, oriented out of it."""
    faces, inner, _ = boundary_faces(mesh.tets, mesh.regions)
    return faces[inner == label]


def organ_surface_nodes(mesh, label, weights=WEIGHTS[0]):
    """Surface nodes of an organ (indices into mesh.points) and their weights.

    weights: 'unit' (w_v = 1, the seed's choice) or 'area' (the node's share of the organ's
    surface area, a third of each adjacent face, scaled so that the mean weight is 1).
    """
    faces = organ_faces(mesh, label)
    nodes = np.unique(faces)
    if weights == "unit":
        return nodes, np.ones(len(nodes))
    area = np.linalg.norm(face_area_normals(mesh.points, faces), axis=1)
    w = np.zeros(len(mesh.points))
    for k in range(3):
        np.add.at(w, faces[:, k], area / 3.0)
    w = w[nodes]
    return nodes, w * (len(nodes) / w.sum())


def surface_input(surface):
    """A reference surface given as a Surface or as a file name (read and checked)."""
    return surface if isinstance(surface, Surface) else read_surface(os.fspath(surface))


def read_surface(path):
    """A closed triangle surface (STL, OBJ, PLY, VTK, VTU, OFF, ...) in mm, checked."""
    import importlib

    if not os.path.isfile(path):
        raise InputError(f"surface file {path} does not exist")
    ext = os.path.splitext(path)[1].lower()
    fmt = {".stl": "stl", ".obj": "obj", ".ply": "ply", ".vtk": "vtk", ".vtu": "vtu",
           ".off": "off", ".xdmf": "xdmf"}.get(ext)
    if fmt is None:
        raise InputError(f"surface file {path}: unknown format '{ext}' (use .stl, .obj, .ply, .vtk, .vtu, .off)")
    try:
        raw = importlib.import_module(f"meshio.{fmt}").read(path)
    except Exception as exc:  # corrupt files raise many kinds of errors in the readers
        text = str(exc).strip()
        raise InputError(f"cannot read surface file {path}: {text.splitlines()[0] if text else 'not a valid ' + fmt + ' file'}") from None
    tris = [c.data for c in raw.cells if c.type == "triangle"]
    if not tris:
        raise InputError(f"surface file {path}: no triangles")
    return make_surface(raw.points, np.concatenate(tris), source=path)


def make_surface(vertices, triangles, source="surface"):
    vertices = np.asarray(vertices, dtype=np.float64)
    triangles = np.asarray(triangles, dtype=np.int64)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise InputError(f"{source}: vertices must be 3-D points")
    if not np.all(np.isfinite(vertices)):
        raise InputError(f"{source}: {int((~np.all(np.isfinite(vertices), axis=1)).sum())} vertices "
                         f"have non-finite coordinates")
    if len(triangles) == 0 or triangles.min() < 0 or triangles.max() >= len(vertices):
        raise InputError(f"{source}: triangles refer to vertices that do not exist")
    # STL stores every triangle with its own vertices: merge coincident ones.
    vertices, inverse = np.unique(np.round(vertices, 9), axis=0, return_inverse=True)
    triangles = inverse.reshape(-1)[triangles]
    triangles = triangles[(triangles[:, 0] != triangles[:, 1]) & (triangles[:, 1] != triangles[:, 2])
                          & (triangles[:, 0] != triangles[:, 2])]
    open_edges = count_open_edges(triangles)
    if open_edges:
        raise InputError(f"{source}: the surface is not closed ({open_edges} edges do not have exactly "
                         f"two triangles); a reference surface must enclose its organ")
    return Surface(vertices, triangles, source)


def count_open_edges(triangles):
    """Edges not shared by exactly two triangles (0 for a closed, manifold surface)."""
    e = np.sort(triangles[:, [[0, 1], [1, 2], [2, 0]]].reshape(-1, 2), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    return int(np.sum(counts != 2))


def boundary_surface(mesh, label):
    """The boundary of a region of a mesh as a Surface (e.g. to make reference surfaces)."""
    faces = organ_faces(mesh, label)
    used, inv = np.unique(faces, return_inverse=True)
    return Surface(mesh.points[used], inv.reshape(-1, 3), source=f"{mesh.source} region {label}")
