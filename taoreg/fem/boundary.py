"""Boundary conditions on a TetMesh: fixed nodes, prescribed displacements, and nodal forces
of pressures and body forces (rank 0, nodes in file order).

Units: mm, kPa, and so forces in mN (1 kPa x 1 mm^2 = 1 mN); a body force in mN/mm^3
(kPa/mm: rho g with rho in kg/mm^3 and g in mm/s^2).
"""
import csv

import numpy as np

from ..errors import InputError
from ..mesh.tetmesh import boundary_faces, face_area_normals, signed_volumes


def region_nodes(mesh, labels):
    """Bool per node: the node belongs to an element of one of the regions."""
    mask = np.zeros(len(mesh.points), dtype=bool)
    sel = np.isin(mesh.regions, list(labels))
    mask[mesh.tets[sel].ravel()] = True
    return mask


def outer_boundary_nodes(mesh):
    faces, _, outer = boundary_faces(mesh.tets, mesh.regions)
    mask = np.zeros(len(mesh.points), dtype=bool)
    mask[faces[outer < 0].ravel()] = True
    return mask


def fixed_nodes(mesh, fixed_labels, fix_outer_boundary, held=None):
    """Bool per node: zero displacement.  Refuses a model that nothing holds in place.

    held: bool per node that prescribed displacements hold (prescribed_nodes), counted
    with the fixed ones in that check; not fixed themselves."""
    missing = sorted(set(fixed_labels) - set(mesh.labels.tolist()))
    if missing:
        raise InputError(f"`fixed_labels`: label(s) {', '.join(map(str, missing))} "
                         f"not in the mesh {mesh.source} (labels: {', '.join(map(str, mesh.labels))})")
    fixed = region_nodes(mesh, fixed_labels)
    if fix_outer_boundary:
        fixed |= outer_boundary_nodes(mesh)
    holding = fixed if held is None else fixed | held
    if not holding.any():
        raise InputError("no fixed node: the model could float away as a rigid body (its stiffness "
                         "matrix is singular); set `fixed_labels` (bone) or "
                         "`fix_outer_boundary`")
    # Three non-collinear fixed nodes suppress all six rigid-body modes.
    p = mesh.points[holding]
    if len(p) < 3 or np.linalg.matrix_rank(p - p.mean(axis=0), tol=1e-9 * np.ptp(mesh.points)) < 2:
        raise InputError("the fixed nodes are too few or all on one line: the model can still rotate "
                         "(singular stiffness matrix); fix more of the mesh")
    return fixed


def prescribed_nodes(mesh, prescribed):
    """The prescribed displacements (nodes, values) as a bool mask per node and an (n, 3)
    array (zero elsewhere): nodes, indices (k,) into the mesh's nodes as read; values (k, 3)
    mm.  Refuses indices out of range or repeated, and values not finite."""
    nodes, values = prescribed
    nodes = np.asarray(nodes).ravel()
    nodes = nodes.astype(np.int64) if nodes.size == 0 else nodes
    values = np.asarray(values, dtype=np.float64)
    n = len(mesh.points)
    if nodes.dtype.kind not in "iu" or values.shape != (len(nodes), 3) or len(np.unique(nodes)) != len(nodes) \
            or (len(nodes) and (nodes.min() < 0 or nodes.max() >= n)) or not np.all(np.isfinite(values)):
        raise InputError(f"`prescribed`: expected distinct node indices in 0..{n - 1} and one finite "
                         f"displacement (3 values) each")
    mask = np.zeros(n, dtype=bool)
    mask[nodes] = True
    U = np.zeros((n, 3))
    U[nodes] = values
    return mask, U


def body_forces(mesh, b, labels=None):
    """Consistent nodal forces (n, 3) of a uniform body force b (3,) (mN/mm^3) on the
    elements of the regions `labels` (None: all): f_i = b vol_T / 4 at each node of each
    tetrahedron T (the integral of b phi_i over T), so that they sum to b times the volume."""
    b = np.asarray(b, dtype=np.float64).reshape(3)
    tets = mesh.tets if labels is None else mesh.tets[np.isin(mesh.regions, list(labels))]
    share = np.repeat(np.abs(signed_volumes(mesh.points, tets)) / 4.0, 4)
    weight = np.bincount(tets.ravel(), weights=share, minlength=len(mesh.points))
    return weight[:, None] * b[None, :]


def pressure_forces(mesh, pressure, against=None, profile=None):
    """Nodal forces (n, 3) of a pressure (kPa) on the boundary of each given region, pointing out of it.

    The consistent loads of a pressure p(x) n on each face: f_i = n_T A_T (2 p_i + p_j + p_k) / 12
    at its nodes (the integral of p n phi_i over the face, exact for p linear on it), so a
    constant pressure puts p A / 3 on each node.  against: if given, only the faces between
    the region and these regions (-1: the outside).  profile(label, points) -> (k,): the
    pressure's variation over the region's wall, a factor of its value at the given node
    positions (default: uniform).
    """
    forces = np.zeros_like(mesh.points)
    if not pressure:
        return forces
    faces, inner, outer = boundary_faces(mesh.tets, mesh.regions)
    if against is not None:
        keep = np.isin(outer, list(against))
        faces, inner = faces[keep], inner[keep]
    an = face_area_normals(mesh.points, faces)
    for label, p in pressure.items():
        if label is None:
            raise InputError("`pressure` needs a value per region, LABEL:VALUE (a default value makes no sense)")
        sel = inner == label
        if not sel.any():
            raise InputError(f"`pressure`: region {label} is not in the mesh {mesh.source}")
        f = faces[sel]
        if profile is None:
            for k in range(3):
                np.add.at(forces, f[:, k], p * an[sel] / 3.0)
            continue
        w = np.asarray(profile(label, mesh.points[f.ravel()]), dtype=np.float64).reshape(-1, 3)
        forces += p * face_loads(len(forces), f, an[sel], w)
    return forces


def face_loads(n, faces, area_normals, w):
    """Consistent nodal loads (n, 3) of a pressure given by its values w (k, 3) at the nodes
    of each face: f_i = n_T A_T (2 w_i + w_j + w_k) / 12, the integral of p n phi_i over the
    face, exact for p linear on it.  area_normals: A_T n_T of each face (k, 3)."""
    out = np.zeros((n, 3))
    for k in range(3):
        share = (w.sum(axis=1) + w[:, k]) / 12.0  # (2 w_k + w_others) / 12
        np.add.at(out, faces[:, k], share[:, None] * area_normals)
    return out


def read_nodal_forces(path, mesh):
    """Nodal forces from a CSV file with header node,fx,fy,fz (node index as in the mesh file, mN)."""
    try:
        with open(path, newline="") as fh:
            rows = list(csv.reader(fh))
    except OSError as exc:
        raise InputError(f"cannot read nodal forces {path}: {exc.strerror}") from None
    if not rows or [h.strip().lower() for h in rows[0]] != ["node", "fx", "fy", "fz"]:
        raise InputError(f"{path}: the first line must be the header node,fx,fy,fz")
    forces = np.zeros_like(mesh.points)
    index_of = {int(n): i for i, n in enumerate(mesh.node_ids)}
    for line, row in enumerate(rows[1:], start=2):
        if not row:
            continue
        try:
            node, f = int(row[0]), np.array([float(x) for x in row[1:4]])
        except (ValueError, IndexError):
            raise InputError(f"{path}, line {line}: expected an integer node and three numbers") from None
        if len(row) != 4 or not np.all(np.isfinite(f)):
            raise InputError(f"{path}, line {line}: expected node,fx,fy,fz with finite values")
        if node not in index_of:
            raise InputError(f"{path}, line {line}: node {node} is not a node of a tetrahedron in {mesh.source}")
        forces[index_of[node]] += f
    return forces
