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

gmsh meshes the whole domain as one volume, bounded by CGAL's outer surface (or by the box,
whose faces it then meshes coarser too), with every interface surface embedded in it, so
that each of its tetrahedra lies on one side of every surface.  gmsh is not asked which
region a tetrahedron is in (it finds a region by the exact set of surfaces that bound it, and
a pocket of tissue between two surfaces made it drop the whole tissue of a pelvic case):
the tetrahedra connected through faces that are not on a surface form one component, and the
orientation of the surface triangles they lie on says its region (classify).  gmsh's
tetrahedra of the organs are dropped for CGAL's.  Last, every region must come out with
CGAL's volume (VOLUME_RTOL; the box's region within the box's area times the facet
distance): a graded mesh that does not is refused, and the caller keeps CGAL's.

Rank 0 only (meshing happens there).  Coordinates as the input mesh's (LPS, mm).
"""
from dataclasses import dataclass

import numpy as np

from ..quiet import captured_stderr, last_line
from .tetmesh import TET_FACES, boundary_faces, face_area_normals, signed_volumes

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



# The box's faces are remeshed by gmsh only when every kept surface lies inside the box by at
# least this fraction of h0: CGAL's surfaces approximate the voxel faces to within the facet
# distance, so one may reach beyond the box and cross gmsh's box faces (the demo's bone does,
# by 0.04 mm).  A surface just inside is meshed, with thin tetrahedra between it and the box
# (on the clinical-size case a bone surface 0.01 mm from the box: a smallest dihedral angle of
# 0.08 degrees, against 2.9 with CGAL's outer surface kept, which costs 33% more tetrahedra).
BOX_CLEARANCE = 1e-3
# A region of the graded mesh whose volume differs from CGAL's by more than this fraction
# (plus, for the region whose box faces gmsh remeshed, the box's area times its distance from
# CGAL's boundary) was not filled right: the grading is refused and CGAL's mesh kept.
VOLUME_RTOL = 1e-6


@dataclass
class Plan:
    """What gmsh is given: the interface triangles (faces, one copy each, oriented out of
    `inner`, `outer` the region beyond or -1 for the outside) split into pieces (piece per
    triangle; kinds: the sorted pair of regions of each piece); boxed: whether the box's faces
    are meshed again by gmsh instead of CGAL's outer pieces; kept: the pieces gmsh receives as
    they are, and used the nodes of their triangles; redo: the regions meshed again."""

    faces: np.ndarray
    inner: np.ndarray
    outer: np.ndarray
    piece: np.ndarray
    kinds: np.ndarray
    boxed: bool
    kept: list
    used: np.ndarray
    redo: list


def box_clearance(points, box):
    """The smallest distance (mm) of the points from the faces of the box (8 corners, i + 2 j
    + 4 k order; negative outside), in the box's own frame (a direction matrix turns it)."""
    axes = np.stack([box[1] - box[0], box[2] - box[0], box[4] - box[0]], axis=1)
    t = np.linalg.solve(axes, (points - box[0]).T).T  # in [0, 1]^3 inside
    length = np.linalg.norm(axes, axis=0)
    return float(np.min(np.minimum(t, 1.0 - t) * length)) if len(points) else np.inf


def plan(points, tets, regions, organs, box, h0):
    """The Plan of graded(), or None when no region is left to mesh again."""
    faces, inner, outer = boundary_faces(tets, regions)
    one = (outer < 0) | (inner < outer)  # one copy of each interface triangle, out of `inner`
    faces, inner, outer = faces[one], inner[one], outer[one]  # -1: the outside (0 may be a label)
    pair = np.sort(np.stack([inner, outer], axis=1), axis=1)
    redo = [int(r) for r in np.unique(regions) if r not in organs]
    if not redo or not np.isin(pair, organs).any():
        return None
    piece, kinds = surface_pieces(faces, pair)
    on_box = kinds[:, 0] == -1
    boxed = False
    if box is not None:  # one region, meshed again, alone on the outer boundary, clear of every kept surface
        alone = set(kinds[on_box, 1].tolist())
        inside = np.unique(faces[np.isin(piece, np.flatnonzero(~on_box))])
        boxed = (len(alone) == 1 and alone <= set(redo)
                 and box_clearance(points[inside], box) > BOX_CLEARANCE * h0)
    kept = [k for k in range(len(kinds)) if not (boxed and on_box[k])]
    return Plan(faces, inner, outer, piece, kinds, boxed, kept, np.unique(faces[np.isin(piece, kept)]), redo)


def fill(points, p, organs, box, h0, band_mm, rate, h_max):
    """gmsh's tetrahedra of the whole domain under the size field, the kept pieces embedded
    (so that every tetrahedron lies on one side of each): (node tags, node coordinates, tets as
    node tags).  The outer boundary is the box (p.boxed) or CGAL's outer pieces."""
    import gmsh

    # interruptible=False: gmsh would set SIGINT to its default action (the process dies
    # without a word) until finalize
    gmsh.initialize(readConfigFiles=False, interruptible=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.option.setNumber("General.NumThreads", 1)  # the same mesh every time
        gmsh.model.add("graded")
        geo = gmsh.model.geo
        surfaces = {k: gmsh.model.addDiscreteEntity(2) for k in p.kept}
        gmsh.model.mesh.addNodes(2, surfaces[p.kept[0]], p.used + 1, points[p.used].ravel())
        for k, s in surfaces.items():
            gmsh.model.mesh.addElementsByType(s, 2, [], (p.faces[p.piece == k] + 1).ravel())
        outer = [s for k, s in surfaces.items() if p.kinds[k][0] == -1]
        volume = geo.addVolume([box_loop(geo, box) if p.boxed else geo.addSurfaceLoop(outer)])
        geo.synchronize()
        gmsh.model.mesh.embed(2, [s for k, s in surfaces.items() if p.kinds[k][0] != -1], 3, volume)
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
        _, _, nodes = gmsh.model.mesh.getElements(3, volume)
        made = np.asarray(nodes[0], dtype=np.int64).reshape(-1, 4) if nodes else np.zeros((0, 4), np.int64)
        return np.asarray(tags, dtype=np.int64), np.asarray(coords, dtype=np.float64).reshape(-1, 3), made
    finally:
        gmsh.finalize()


def _face_ids(sorted_faces, n):
    """(number of distinct faces, the id of each face): rows of node indices below n,
    sorted within each row."""
    if float(n) ** 3 < 2.0**62:  # one integer per face: far faster than unique rows
        a, b, c = sorted_faces.T
        _, ids = np.unique((a * n + b) * n + c, return_inverse=True)
    else:
        _, ids = np.unique(sorted_faces, axis=0, return_inverse=True)
    ids = ids.ravel()
    return ids.max() + 1, ids


def classify(p, tags, coords, made, theirs):
    """The region of each of gmsh's tetrahedra, from the kept triangles they lie on: the
    tetrahedra connected through faces that are not kept triangles form a component inside
    one region, and a kept triangle, oriented out of its `inner` region, says which of its two
    regions a tetrahedron on it lies in (by the side of its fourth node); theirs: gmsh's index
    (into coords) of each of our nodes on a kept triangle.  A component that
    meets no kept triangle lies on the remeshed box alone, in the box's region.  Returns the
    regions, or (None, why) when the triangles disagree or a component cannot be placed."""
    from scipy import sparse
    from scipy.sparse import csgraph

    index = np.zeros(tags.max() + 1, dtype=np.int64)
    index[tags] = np.arange(len(tags))
    tets = index[made]
    m = len(tets)
    faces = tets[:, TET_FACES].reshape(-1, 3)
    kept = np.isin(p.piece, p.kept)
    barrier = theirs[p.faces[kept]]
    keys, ids = _face_ids(np.sort(np.concatenate([barrier, faces]), axis=1), len(tags))
    wall = np.zeros(keys, dtype=bool)
    wall[ids[:len(barrier)]] = True
    face_id = ids[len(barrier):]
    owner = np.repeat(np.arange(m), 4)
    order = np.argsort(face_id, kind="stable")
    same = np.flatnonzero((face_id[order][1:] == face_id[order][:-1]) & ~wall[face_id[order][1:]])
    a, b = owner[order[same]], owner[order[same + 1]]
    graph = sparse.coo_matrix((np.ones(len(a)), (a, b)), shape=(m, m))
    n_comp, comp = csgraph.connected_components(graph, directed=False)
    # each tetrahedron face on a kept triangle: the side of the tetrahedron's fourth node
    on = np.flatnonzero(wall[face_id])
    which = np.full(keys, -1, dtype=np.int64)
    which[ids[:len(barrier)]] = np.arange(len(barrier))
    tri = which[face_id[on]]
    x = coords[barrier[tri]]
    normal = np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0])  # out of `inner`
    fourth = coords[tets[owner[on], on % 4]]  # TET_FACES[f] leaves out node f
    side = np.einsum("ij,ij->i", fourth - x[:, 0], normal)
    region = np.where(side < 0, p.inner[kept][tri], p.outer[kept][tri])
    votes = np.full(n_comp, -2, dtype=np.int64)
    votes[comp[owner[on]]] = region
    if np.any(votes[comp[owner[on]]] != region) or np.any(region == -1):
        return None, "gmsh's tetrahedra cross a kept surface"
    unplaced = votes == -2
    if unplaced.any():
        if not p.boxed:
            return None, "part of gmsh's mesh meets no kept surface"
        votes[unplaced] = int(p.kinds[p.kinds[:, 0] == -1][0, 1])
    return votes[comp], None


def check_volumes(points, tets, regions, new_points, new_tets, new_regions, box_region, box_slack):
    """None when every region of CGAL's mesh is in the graded one with its volume (to
    VOLUME_RTOL, and box_slack mm^3 more for the region on the remeshed box), else why not."""
    old = signed_volumes(points, tets)
    new = signed_volumes(new_points, new_tets)
    for r in np.unique(regions):
        v0, v1 = old[regions == r].sum(), new[new_regions == r].sum()
        slack = VOLUME_RTOL * v0 + (box_slack if r == box_region else 0.0)
        if not abs(v1 - v0) <= slack:
            return f"region {int(r)} came out with {v1:.6g} mm^3 instead of CGAL's {v0:.6g}"
    return None


def shared_nodes(points, used, coords):
    """gmsh renumbers the nodes; its nodes on the kept surfaces are ours by their coordinates,
    which it keeps to the bit.  Returns (ours: for each gmsh node our index or -1 for a new
    one, theirs: for each of our nodes gmsh's index, -1 where none)."""
    _, inverse = np.unique(np.concatenate([points[used], coords]), axis=0, return_inverse=True)
    inverse = inverse.ravel()
    at = np.full(inverse.max() + 1, -1, dtype=np.int64)
    at[inverse[:len(used)]] = used
    ours = at[inverse[len(used):]]
    theirs = np.full(len(points), -1, dtype=np.int64)
    theirs[ours[ours >= 0]] = np.flatnonzero(ours >= 0)
    return ours, theirs


def merge(points, tets, regions, organs, ours, tags, coords, made, made_regions):
    """The organs' tetrahedra and gmsh's of the other regions in one mesh: (points, tets,
    regions), unused nodes dropped; ours: shared_nodes'."""
    node = ours.copy()  # per gmsh node: our index, or -1 for a new one
    fresh = node < 0
    node[fresh] = len(points) + np.arange(int(fresh.sum()))
    index = np.zeros(tags.max() + 1, dtype=np.int64)
    index[tags] = node
    all_points = np.concatenate([points, coords[fresh]])
    keep, theirs = np.isin(regions, organs), ~np.isin(made_regions, organs)
    out_tets = np.concatenate([tets[keep], index[made[theirs]]])
    out_regions = np.concatenate([regions[keep], made_regions[theirs].astype(regions.dtype)])
    used_nodes = np.unique(out_tets)
    renumber = np.full(len(all_points), -1, dtype=np.int64)
    renumber[used_nodes] = np.arange(len(used_nodes))
    return all_points[used_nodes], renumber[out_tets], out_regions


def graded(points, tets, regions, organs, band_mm, rate, max_size_mm, box=None, facet_distance=0.0, gmsh=None):
    """The mesh with every region but the organs meshed again by gmsh under the size field of
    the module docstring: ((points, tets, regions), None), the organs' tetrahedra and all
    interface triangles unchanged; or (None, the reason) when gmsh cannot, or its mesh does not
    give every region its volume (then the caller keeps the mesh it has).  band_mm: distance
    (mm) from the organs within which the size stays h0; rate: growth of the edge length per
    mm beyond it; max_size_mm: largest circumradius.  box: the 8 corners (i + 2 j + 4 k order)
    of the meshed box: where only one region meets the outer boundary, gmsh meshes its faces
    again (coarser) too; facet_distance: how far CGAL's outer surface may lie from the box;
    gmsh: what runs fill (a mesher.Mesher's task "fill"; None: fill itself, in this process)."""
    organs = [int(o) for o in organs]
    h0 = median_edge(points, tets[np.isin(regions, organs)])
    p = plan(points, tets, regions, organs, box, h0)
    if p is None:
        return None, "nothing to grade"
    h_max = max(h0, max_size_mm * EDGE_PER_CIRCUMRADIUS)
    with captured_stderr() as log:
        try:
            tags, coords, made = (gmsh or fill)(points, p, organs, box, h0, band_mm, rate, h_max)
        except Exception as exc:  # gmsh raises Exception with its last error
            return None, str(exc).strip().splitlines()[0] if str(exc).strip() else last_line(log)
    if not len(made):
        return None, last_line(log) or "gmsh made no tetrahedra"
    ours, theirs = shared_nodes(points, p.used, coords)
    if np.any(theirs[p.used] < 0):
        return None, "gmsh moved nodes of the kept surfaces"
    made_regions, why = classify(p, tags, coords, made, theirs)
    if why:
        return None, why
    mesh = merge(points, tets, regions, organs, ours, tags, coords, made, made_regions)
    box_region, slack = None, 0.0
    if p.boxed:
        box_region = int(p.kinds[p.kinds[:, 0] == -1][0, 1])
        area = np.linalg.norm(face_area_normals(points, p.faces[p.outer == -1]), axis=1).sum()
        slack = area * facet_distance
    why = check_volumes(points, tets, regions, *mesh, box_region, slack)
    return (None, why) if why else (mesh, None)
