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
from ..labels import label_text
from ..mesh.tetmesh import boundary_faces, face_area_normals

# How a surface node is weighted in the misfit: 1 (the seed), or its share of the organ's area.
WEIGHTS = ("unit", "area")
# A reference surface and the mesh region of its organ are one organ in mm in one frame: their
# bounding boxes meet, and their sizes (the boxes' diagonals) differ by at most SIZE_FACTOR
# (a bladder that fills changes its size by less than 3; metres against mm is 1000, cm 10).
SIZE_FACTOR = 5.0
# No coordinate in mm of a body, even in a scanner's frame, is beyond 100 m of the origin.
MAX_COORDINATE_MM = 1e5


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


def check_placement(mesh, reference_surfaces, names=None):
    """Rank 0: refuse, with one line naming the surface file, reference surfaces that cannot
    be the mesh's organs as they are placed: coordinates (the mesh's too) that are not finite
    or lie beyond MAX_COORDINATE_MM, a surface whose bounding box does not meet that of its
    organ's region of the mesh, or whose size (the box's diagonal) differs from the region's
    by more than SIZE_FACTOR.  Without it a mesh 1000 mm away, in metres or scaled by 1e30
    ran to its end on garbage.  An organ that is no region of the mesh is left to
    taoreg.inverse.roles, which says so."""
    names = names or {}
    _check_coordinates(mesh.points, f"mesh {mesh.source}")
    for label, s in reference_surfaces.items():
        _check_coordinates(s.vertices, f"reference surface {label}:{s.source}")
    for label, s in reference_surfaces.items():
        inside = mesh.regions == label
        if not inside.any():
            continue
        nodes = mesh.points[np.unique(mesh.tets[inside])]
        mlo, mhi = nodes.min(axis=0), nodes.max(axis=0)
        slo, shi = s.vertices.min(axis=0), s.vertices.max(axis=0)
        what = f"reference surface {label}:{s.source}"
        region = f"the mesh's region {label_text(label, names)}"
        dm, ds = float(np.linalg.norm(mhi - mlo)), float(np.linalg.norm(shi - slo))
        ratio = max(dm, ds) / max(min(dm, ds), 1e-300)
        if ratio > SIZE_FACTOR:
            raise InputError(f"{what} is {ratio:.4g} times {'larger' if ds > dm else 'smaller'} than {region} "
                             f"(bounding-box diagonals {ds:.4g} mm and {dm:.4g} mm; one organ's differ by at most "
                             f"a factor {SIZE_FACTOR:g}): are both in mm?")
        gap = np.maximum(0.0, np.maximum(slo - mhi, mlo - shi))
        if np.any(gap > 0):
            raise InputError(f"{what} lies {float(np.linalg.norm(gap)):.4g} mm from {region} (boxes do not "
                             f"overlap): are both in mm, in the same frame?")


def _check_coordinates(points, what):
    finite = np.isfinite(points).all(axis=1)
    if not finite.all():
        raise InputError(f"{what}: {int((~finite).sum())} points have non-finite coordinates")
    reach = float(np.abs(points).max()) if len(points) else 0.0
    if reach > MAX_COORDINATE_MM:
        raise InputError(f"{what}: coordinates reach {reach:.3g} mm, beyond {MAX_COORDINATE_MM:g} mm (100 m) "
                         f"of the origin: are they in mm?")


def boundary_surface(mesh, label):
    """The boundary of a region of a mesh as a Surface (e.g. to make reference surfaces)."""
    faces = organ_faces(mesh, label)
    used, inv = np.unique(faces, return_inverse=True)
    return Surface(mesh.points[used], inv.reshape(-1, 3), source=f"{mesh.source} region {label}")
