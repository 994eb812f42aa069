"""A graded mesh: the tissue (and the fixed regions) meshed again with gmsh, under a size field
that grows with the distance to the nearest organ surface.

CGAL meshes the label image with faces that conform to every label boundary (labels.py), but
through pygalmesh it takes one size per region, not a field.  Here the organs keep CGAL's
tetrahedra and every surface keeps CGAL's triangles (so the mesh still conforms, organs
alike); the regions between them are filled again by gmsh's Delaunay mesher with element
sizes (edge lengths, mm)

    h(d) = h0                                 for d <= band
    h(d) = min(h0 + rate (d - band), h_max)   beyond,

d the distance to the nearest organ surface, h0 the median edge of the organs' tetrahedra
(CGAL's, at size_mm: the tissue next to an organ is meshed as the organ is), h_max the edge of a
regular tetrahedron of circumradius tissue_size.  The band keeps the elements of the organs'
size where the tissue between loaded walls deforms most; beyond it, where the
displacement is smooth, they grow.

Rank 0 only (meshing happens there).  Coordinates as the input mesh's (LPS, mm).
"""
from dataclasses import dataclass

import numpy as np

from ..quiet import captured_stderr, last_line
from .tetmesh import boundary_faces

# A regular tetrahedron's edge over its circumradius: CGAL's sizes are circumradii, gmsh's edges.
EDGE_PER_CIRCUMRADIUS = np.sqrt(8.0 / 3.0)


def median_edge(points, tets):
    """The median edge length of the tetrahedra."""
    a, b = np.triu_indices(4, 1)
    return float(np.median(np.linalg.norm(points[tets[:, a]] - points[tets[:, b]], axis=2)))


def edge_components(faces):
    """Component of each triangle, triangles connected through shared edges."""
    from scipy import sparse
    from scipy.sparse import csgraph

    edges = np.sort(faces[:, [[0, 1], [1, 2], [2, 0]]].reshape(-1, 2), axis=1)
    _, edge_id = np.unique(edges, axis=0, return_inverse=True)
    tri = np.repeat(np.arange(len(faces)), 3)
    incidence = sparse.coo_matrix((np.ones(len(tri)), (tri, edge_id.ravel())), shape=(len(faces), edge_id.max() + 1))
    adjacency = (incidence @ incidence.T).tocsr()
    return csgraph.connected_components(adjacency, directed=False)[1]


def surface_pieces(faces, pair):
    """The interface triangles split into pieces: one per pair of regions and edge-connected
    component, (piece of each triangle, the pair of regions of each piece)."""
    piece = np.zeros(len(faces), dtype=np.int64)
    pairs = []
    kinds, which = np.unique(pair, axis=0, return_inverse=True)
    for k, kind in enumerate(kinds):
        sel = np.flatnonzero(which.ravel() == k)
        comp = edge_components(faces[sel])
        piece[sel] = len(pairs) + comp
        pairs += [tuple(kind)] * (comp.max() + 1)
    return piece, np.array(pairs)


def volumes_of(points, faces, piece, sign, pieces):
    """The regions bounded by the given pieces, each as its loops of pieces, the outer one
    first.  sign (per triangle): +1 where its orientation points out of the region, -1 where
    into it.  A closed shell of positive enclosed volume bounds the region from outside, one
    of negative volume is a hole (an organ or bone inside the tissue); each hole goes into the
    outer shell whose box holds it."""
    sel = np.flatnonzero(np.isin(piece, pieces))
    comp = edge_components(faces[sel])
    outers, holes = [], []
    for c in range(comp.max() + 1):
        f = faces[sel[comp == c]]
        x = points[f]
        enclosed = np.sum(sign[sel[comp == c]] * np.einsum("ij,ij->i", x[:, 0], np.cross(x[:, 1], x[:, 2]))) / 6.0
        p = points[np.unique(f)]
        shell = (p.min(axis=0), p.max(axis=0), sorted(set(piece[sel[comp == c]].tolist())))
        (outers if enclosed > 0 else holes).append(shell)
    loops = [[shell[2]] for shell in outers]
    for lo, hi, hole in holes:
        inside = [k for k, (a, b, _) in enumerate(outers) if np.all(a <= lo) and np.all(hi <= b)]
        if inside:
            loops[min(inside, key=lambda k: np.prod(outers[k][1] - outers[k][0]))].append(hole)
    return loops


# The box's corners are numbered by their (i, j, k) in {0, 1}^3 (corner = i + 2 j + 4 k);
# each face is a loop of four corners.
BOX_FACES = ((0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5))


def box_loop(geo, corners):
    """A gmsh geo surface loop of the box (hexahedron) with these 8 corners: its faces are
    meshed by gmsh under the size field, so the mesh coarsens towards the outer boundary too."""
    points = [geo.addPoint(*map(float, c)) for c in corners]
    lines = {}

    def line(a, b):
        if (b, a) in lines:
            return -lines[(b, a)]
        lines[(a, b)] = geo.addLine(points[a], points[b])
        return lines[(a, b)]

    faces = [geo.addPlaneSurface([geo.addCurveLoop([line(f[i], f[(i + 1) % 4]) for i in range(4)])])
             for f in BOX_FACES]
    return geo.addSurfaceLoop(faces)


@dataclass
class Plan:
    """What gmsh is given: the interface triangles (faces) split into pieces (piece per
    triangle, the regions on either side of each piece in kinds), and for each region to mesh
    again its parts, each a list of loops of pieces (the outer first); boxed: the parts whose
    outer loop is the box; kept: the pieces gmsh receives as they are, and used the nodes of
    their triangles."""

    faces: np.ndarray
    piece: np.ndarray
    kinds: np.ndarray
    parts: dict
    boxed: set
    kept: list
    used: np.ndarray


def plan(points, tets, regions, organs, box):
    """The Plan of graded(), or None when no region is left to mesh again."""
    faces, inner, outer = boundary_faces(tets, regions)
    one = (outer < 0) | (inner < outer)  # one copy of each interface triangle, out of `inner`
    faces, inner, outer = faces[one], inner[one], outer[one]  # -1: the outside (0 may be a label)
    pair = np.sort(np.stack([inner, outer], axis=1), axis=1)
    redo = [int(r) for r in np.unique(regions) if r not in organs]
    if not redo or not np.isin(pair, organs).any():
        return None
    piece, kinds = surface_pieces(faces, pair)
    parts = {r: volumes_of(points, faces, piece, np.where(inner == r, 1.0, -1.0),
                           [k for k, kind in enumerate(kinds) if r in kind]) for r in redo}
    boxed = set()
    if box is not None:  # the one part whose outer loop lies wholly on the outer boundary
        boxed = {(r, i) for r, rp in parts.items() for i, loops in enumerate(rp)
                 if all(kinds[k][0] == -1 for k in loops[0])}
        if len(boxed) != 1:  # e.g. debris with outer faces of its own: the box would be meshed twice
            boxed = set()
    kept = sorted({k for r, rp in parts.items() for i, loops in enumerate(rp)
                   for j, loop in enumerate(loops) if not (j == 0 and (r, i) in boxed) for k in loop})
    return Plan(faces, piece, kinds, parts, boxed, kept, np.unique(faces[np.isin(piece, kept)]))


def fill(points, p, organs, box, h0, band_mm, rate, h_max):
    """gmsh's tetrahedra of the Plan's regions under the size field: (node tags, node
    coordinates, [(region, tets as node tags)])."""
    import gmsh

    gmsh.initialize(readConfigFiles=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.option.setNumber("General.NumThreads", 1)  # the same mesh every time
        gmsh.model.add("graded")
        geo = gmsh.model.geo
        surfaces = {k: gmsh.model.addDiscreteEntity(2) for k in p.kept}
        gmsh.model.mesh.addNodes(2, surfaces[p.kept[0]], p.used + 1, points[p.used].ravel())
        for k, s in surfaces.items():
            gmsh.model.mesh.addElementsByType(s, 2, [], (p.faces[p.piece == k] + 1).ravel())
        volumes = [(r, geo.addVolume([box_loop(geo, box) if j == 0 and (r, i) in p.boxed
                                      else geo.addSurfaceLoop([surfaces[k] for k in loop])
                                      for j, loop in enumerate(loops)]))
                   for r, rp in p.parts.items() for i, loops in enumerate(rp)]
        geo.synchronize()
        field = gmsh.model.mesh.field
        distance = field.add("Distance")
        field.setNumbers(distance, "SurfacesList", [s for k, s in surfaces.items() if np.isin(p.kinds[k], organs).any()])
        size = field.add("MathEval")
        h0, rate, band_mm, h_max = (repr(float(x)) for x in (h0, rate, band_mm, h_max))  # plain numbers for gmsh
        field.setString(size, "F", f"Min({h0} + {rate} * Max(F{distance} - {band_mm}, 0), {h_max})")
        field.setAsBackgroundMesh(size)
        # the sizes come from the field alone, not from the (fine) surfaces; Delaunay, optimized
        for name, value in (("Mesh.MeshSizeExtendFromBoundary", 0), ("Mesh.MeshSizeFromPoints", 0),
                            ("Mesh.MeshSizeFromCurvature", 0), ("Mesh.Algorithm3D", 1), ("Mesh.Optimize", 1)):
            gmsh.option.setNumber(name, value)
        gmsh.model.mesh.generate(3)
        tags, coords, _ = gmsh.model.mesh.getNodes()
        made = []
        for r, v in volumes:
            _, _, nodes = gmsh.model.mesh.getElements(3, v)
            made.append((r, np.asarray(nodes[0], dtype=np.int64).reshape(-1, 4) if nodes else np.zeros((0, 4), np.int64)))
        return np.asarray(tags, dtype=np.int64), np.asarray(coords, dtype=np.float64).reshape(-1, 3), made
    finally:
        gmsh.finalize()


def merge(points, tets, regions, organs, used, tags, coords, made):
    """The organs' tetrahedra and gmsh's in one mesh: (points, tets, regions), unused nodes
    dropped.  gmsh renumbers the nodes; its nodes on the surfaces are ours by their
    coordinates, which it keeps to the bit, and the others are new."""
    _, inverse = np.unique(np.concatenate([points[used], coords]), axis=0, return_inverse=True)
    inverse = inverse.ravel()
    ours = np.full(inverse.max() + 1, -1, dtype=np.int64)
    ours[inverse[:len(used)]] = used
    node = ours[inverse[len(used):]]  # per gmsh node: our index, or -1 for a new one
    fresh = node < 0
    node[fresh] = len(points) + np.arange(int(fresh.sum()))
    index = np.zeros(tags.max() + 1, dtype=np.int64)
    index[tags] = node
    all_points = np.concatenate([points, coords[fresh]])
    keep = np.isin(regions, organs)
    out_tets = np.concatenate([tets[keep]] + [index[t] for _, t in made])
    out_regions = np.concatenate([regions[keep]] + [np.full(len(t), r, dtype=regions.dtype) for r, t in made])
    used_nodes = np.unique(out_tets)
    renumber = np.full(len(all_points), -1, dtype=np.int64)
    renumber[used_nodes] = np.arange(len(used_nodes))
    return all_points[used_nodes], renumber[out_tets], out_regions


def graded(points, tets, regions, organs, band_mm, rate, max_size_mm, box=None):
    """The mesh with every region but the organs meshed again by gmsh under the size field of
    the module docstring: ((points, tets, regions), None), the organs' tetrahedra and all
    interface triangles unchanged; or (None, the reason) when gmsh cannot (then the caller
    keeps the mesh it has).  band_mm: distance (mm) from the organs within which the size
    stays h0; rate: growth of the edge length per mm beyond it; max_size_mm: largest
    circumradius.  box: the 8 corners (i + 2 j + 4 k order) of the meshed box: where only one
    region meets the outer boundary, gmsh meshes its faces again (coarser) too."""
    p = plan(points, tets, regions, organs, box)
    if p is None:
        return None, "nothing to grade"
    h0 = median_edge(points, tets[np.isin(regions, organs)])
    h_max = max(h0, max_size_mm * EDGE_PER_CIRCUMRADIUS)
    with captured_stderr() as log:
        try:
            tags, coords, made = fill(points, p, organs, box, h0, band_mm, rate, h_max)
        except Exception as exc:  # gmsh raises Exception with its last error
            return None, str(exc).strip().splitlines()[0] if str(exc).strip() else last_line(log)
    if not sum(len(t) for _, t in made):
        return None, last_line(log) or "gmsh made no tetrahedra"
    return merge(points, tets, regions, organs, p.used, tags, coords, made), None
