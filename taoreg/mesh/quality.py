"""Element quality of a tetrahedral mesh: dihedral angles, slivers, radius ratios, inversions."""
import numpy as np

from .tetmesh import TET_FACES, signed_volumes

# A tetrahedron whose smallest dihedral angle is below this is counted as a sliver: such
# flat elements are the ones that hurt the conditioning of K.  CGAL's exuder removes the
# slivers it finds (in the tests the smallest dihedral angle left is above 6 degrees).
SLIVER_DEGREES = 5.0


def quality(mesh, sliver_degrees=SLIVER_DEGREES):
    """Element quality of a TetMesh, vectorized over all tetrahedra.

    min_dihedral_deg, max_dihedral_deg: extreme dihedral angles over all tetrahedra (degrees).
    slivers: tetrahedra whose smallest dihedral angle is below sliver_degrees.
    inverted: tetrahedra with non-positive volume as the mesher made them
    (mesh.inverted_by_mesher when the mesh comes from mesh_from_labels; otherwise as stored).
    radius_ratio_min/mean: 3 r_in / R_circ, 1 for a regular tetrahedron, 0 for a flat one.
    """
    x = mesh.points[mesh.tets]
    f = x[:, TET_FACES]  # (m, 4 faces, 3 nodes, 3)
    n = np.cross(f[:, :, 1] - f[:, :, 0], f[:, :, 2] - f[:, :, 0])
    area2 = np.linalg.norm(n, axis=2)  # twice the face areas
    u = n / np.maximum(area2, np.finfo(float).tiny)[..., None]
    # Dihedral angle along the edge shared by faces a and b: pi minus the angle between
    # their outward normals (both flip for an inverted element, so the angle does not).
    a, b = np.triu_indices(4, 1)
    cos = np.clip(np.einsum("mkd,mkd->mk", u[:, a], u[:, b]), -1.0, 1.0)
    dihedral = 180.0 - np.degrees(np.arccos(cos))  # (m, 6)

    vol = signed_volumes(mesh.points, mesh.tets)
    absv = np.abs(vol)
    d = x[:, 1:] - x[:, :1]
    sq = np.einsum("mkd,mkd->mk", d, d)
    num = (sq[:, 0, None] * np.cross(d[:, 1], d[:, 2]) + sq[:, 1, None] * np.cross(d[:, 2], d[:, 0])
           + sq[:, 2, None] * np.cross(d[:, 0], d[:, 1]))
    with np.errstate(divide="ignore", invalid="ignore"):
        r_in = 3.0 * absv / (0.5 * area2.sum(axis=1))
        r_circ = np.linalg.norm(num, axis=1) / (12.0 * absv)
        ratio = np.nan_to_num(3.0 * r_in / r_circ, nan=0.0, posinf=0.0)
    min_dihedral = dihedral.min(axis=1)
    inverted = getattr(mesh, "inverted_by_mesher", None)
    return {
        "tetrahedra": int(len(mesh.tets)),
        "nodes": int(len(mesh.points)),
        "min_dihedral_deg": float(min_dihedral.min()),
        "max_dihedral_deg": float(dihedral.max()),
        "sliver_threshold_deg": float(sliver_degrees),
        "slivers": int(np.sum(min_dihedral < sliver_degrees)),
        "inverted": int(np.sum(vol <= 0)) if inverted is None else int(inverted),
        "radius_ratio_min": float(ratio.min()),
        "radius_ratio_mean": float(ratio.mean()),
        "volume_min": float(absv.min()),
    }
