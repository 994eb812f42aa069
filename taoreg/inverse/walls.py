"""The loaded organs' walls, on rank 0 in the mesh's numbering: their faces, their P1 matrices,
their smoothest modes, and the matrices of the pressure and traction load models built on them
(taoreg.inverse.loads distributes them).

A wall is an organ's faces against the regions that are not organs (the tissue, the bone, the
outside); its matrices are P1 over the wall's nodes (sorted mesh node numbers): the
Laplace-Beltrami stiffness L and the mass M (mm^2).  Loads at `unloaded` nodes (the fixed
nodes and the surfaces of passive organs, as in the nodal model) are zero.  Dofs are 3 i + d
of mesh node i; forces in mN, pressures and tractions in kPa.

The outer boundary (`boundary_modes`) is treated as a wall too: the mesh's faces against the
outside, less those of the fixed regions (outer_surface), carry a traction t(x) =
sum_k t_k phi_k(x) in the surface's `boundary_modes` smoothest distributions phi_k
(wall_modes), each with its 3 components t_k (kPa): loads that reach the organs from outside
(the pelvic floor, breathing, a probe).  The consistent nodal loads of mode k along axis d are
F_i = e_d integral of phi_k phi_i = e_d (M phi_k)_i (boundary_basis), zero at fixed nodes.
"""
import numpy as np
from scipy import sparse

# the organ key of the outer boundary's terms in a load model's (organ, term) list
OUTER = "outer"
# walls of up to this many nodes get their pressure modes from a dense eigensolver
DENSE_MODES_MAX = 4000


def wall_matrices(points, faces):
    """The P1 stiffness L (Laplace-Beltrami) and mass M of a triangulated wall, over its
    nodes: (nodes, L, M), sparse, in the order of nodes (sorted mesh node numbers)."""
    nodes, local = np.unique(faces, return_inverse=True)
    tri = local.reshape(-1, 3)
    p = points[nodes][tri]  # (k, 3 corners, 3)
    e = np.stack([p[:, 2] - p[:, 1], p[:, 0] - p[:, 2], p[:, 1] - p[:, 0]], axis=1)  # opposite each corner
    area = 0.5 * np.linalg.norm(np.cross(e[:, 0], e[:, 1]), axis=1)
    rows, cols = np.repeat(tri, 3, axis=1).ravel(), np.tile(tri, (1, 3)).ravel()
    stiff = (np.einsum("kid,kjd->kij", e, e) / (4 * area)[:, None, None]).ravel()
    mass = (area[:, None, None] * (np.ones((3, 3)) + np.eye(3)) / 12.0).ravel()
    n = len(nodes)
    L = sparse.csr_matrix((stiff, (rows, cols)), shape=(n, n))
    M = sparse.csr_matrix((mass, (rows, cols)), shape=(n, n))
    return nodes, L, M


def loaded_walls(mesh, loaded, organs):
    """The faces of each loaded organ's wall: its faces against the regions that are not
    organs (the tissue, the bone, the outside), {organ: faces}."""
    from ..mesh.tetmesh import boundary_faces

    faces, inner, outer = boundary_faces(mesh.tets, mesh.regions)
    against = [int(l) for l in mesh.labels if l not in organs] + [-1]
    return {organ: faces[(inner == organ) & np.isin(outer, against)] for organ in loaded}


def wall_modes(points, faces, count):
    """The `count` smoothest pressure distributions over a wall, at its nodes: the lowest
    eigenfunctions of its Laplace-Beltrami operator, P1 on the wall's triangles,

        L v = lambda M v,   L_ij = sum_T e_i.e_j / (4 A_T),   M_ij = sum_T A_T (1 + delta_ij) / 12,

    (e_i: the edge of T opposite node i; natural boundary conditions on an open wall).  Mode
    0 is the constant; the next ones vary over the wall on ever shorter lengths (on a tube:
    along it, then around it).  Each is scaled to unit RMS over the wall (v^T M v = area)
    with its largest entry positive.  Returns (nodes, modes (len(nodes), count))."""
    from scipy.linalg import eigh
    from scipy.sparse.linalg import eigsh

    nodes, L, M = wall_matrices(points, faces)
    n = len(nodes)
    area = M.sum()
    count = min(count, n)
    if n <= DENSE_MODES_MAX:
        _, v = eigh(L.toarray(), M.toarray(), subset_by_index=[0, count - 1])
    else:  # shift-invert just below 0, L being singular; a fixed start vector for reproducibility
        _, v = eigsh(L.tocsc(), k=count, M=M.tocsc(), sigma=-1e-6 * abs(L).max(), v0=np.ones(n))
    v = v[:, :count]
    v *= np.sqrt(area / np.einsum("ik,ik->k", v, M @ v))
    v *= np.where(v.max(axis=0) >= -v.min(axis=0), 1.0, -1.0)
    return nodes, v


def pressure_basis(mesh, loaded, organs, unloaded, modes):
    """Rank 0: the columns of B in the mesh's node order, a sparse (3 n, n_params) matrix (mN
    per kPa), and the (organ, term) of each column.

    loaded: the organs whose walls carry a pressure; organs: every matched organ (a wall is an
    organ's faces against the regions that are not organs); unloaded: bool per node (no load
    there: the fixed nodes and the surfaces of passive organs, as in the nodal model); modes: how many of each wall's smoothest pressure distributions (wall_modes; 1:
    a uniform pressure)."""
    from ..fem.boundary import face_loads
    from ..mesh.tetmesh import face_area_normals

    columns, terms = [], []
    n = len(mesh.points)
    for organ, wall in loaded_walls(mesh, loaded, organs).items():
        an = face_area_normals(mesh.points, wall)
        nodes, v = wall_modes(mesh.points, wall, modes)
        at = np.zeros(n)
        for k in range(v.shape[1]):
            at[nodes] = v[:, k]
            F = face_loads(n, wall, an, at[wall])
            F[unloaded] = 0.0
            columns.append(sparse.csc_matrix(F.reshape(-1, 1)))
            terms.append((int(organ), f"mode{k}"))
    if not columns:  # no organ's wall loaded (the outer boundary alone may be)
        return sparse.csr_matrix((3 * n, 0)), terms
    return sparse.hstack(columns).tocsr(), terms


def outer_surface(mesh, fixed_labels):
    """The faces of the mesh's outer boundary (against the outside) that are not faces of a
    fixed region (the bone's outside is held, not loaded)."""
    from ..mesh.tetmesh import boundary_faces

    faces, inner, outer = boundary_faces(mesh.tets, mesh.regions)
    return faces[(outer < 0) & ~np.isin(inner, list(fixed_labels))]


def boundary_basis(mesh, faces, unloaded, modes):
    """Rank 0: the columns of B of a traction on the outer surface `faces` (outer_surface),
    in the mesh's node order: a sparse (3 n, 3 modes) matrix (mN per kPa), column 3 k + d
    the loads of a unit traction along axis d distributed as the surface's mode k
    (wall_modes: mode 0 uniform, each of unit RMS, its first clearly nonzero entry positive),
    F_i = e_d (M phi_k)_i, zero at the `unloaded` nodes (the fixed ones); and the
    ("outer", "mode{k} {x|y|z}") of each column."""
    nodes, v = wall_modes(mesh.points, faces, modes)
    # each mode's sign by its first clearly nonzero entry: wall_modes' largest-entry rule ties
    # on the nearly odd modes of a symmetric surface, which rounding then flips from run to run
    first = np.argmax(np.abs(v) > 1e-3 * np.abs(v).max(axis=0), axis=0)
    v *= np.sign(v[first, np.arange(v.shape[1])])
    _, _, M = wall_matrices(mesh.points, faces)
    n = len(mesh.points)
    keep = ~unloaded[nodes]
    Mv = (M @ v)[keep]  # (kept nodes, modes): the integral of phi_k phi_i over the surface
    rows, cols, vals, terms = [], [], [], []
    for k in range(v.shape[1]):
        for d in range(3):
            rows.append(3 * nodes[keep] + d)
            cols.append(np.full(int(keep.sum()), 3 * k + d))
            vals.append(Mv[:, k])
            terms.append((OUTER, f"mode{k} {'xyz'[d]}"))
    B = sparse.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                          shape=(3 * n, 3 * v.shape[1]))
    return B, terms


def traction_matrices(mesh, loaded, organs, unloaded):
    """Rank 0: the traction's nodes (the walls' nodes that are not `unloaded`: fixed nodes, a
    passive organ's surface; mesh node order)
    and, over them, M x I3 (rows: every node's dofs) and L x I3 as sparse matrices in the
    mesh's numbering (dof 3 i + d; parameter 3 k + d of the k-th traction node)."""
    walls = np.concatenate(list(loaded_walls(mesh, loaded, organs).values()))
    nodes, L, M = wall_matrices(mesh.points, walls)
    keep = ~unloaded[nodes]
    M, L = M[:, keep], L[keep][:, keep]
    n = len(mesh.points)
    rows = sparse.csr_matrix((np.ones(len(nodes)), (nodes, np.arange(len(nodes)))), shape=(n, len(nodes)))
    M = (sparse.diags((~unloaded).astype(np.float64)) @ rows @ M).tocsr()  # no load at an unloaded node
    I3 = sparse.identity(3, format="csr")
    return nodes[keep], sparse.kron(M, I3).tocsr(), sparse.kron(L, I3).tocsr()
