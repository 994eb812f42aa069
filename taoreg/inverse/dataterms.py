"""The data terms beyond the surfaces, built for a distributed model: which voxels and points
they see, located once in the undeformed mesh (taoreg.inverse.image, taoreg.inverse.pairs).

Collective: the mesh, the images and the pairs are given on rank 0 (None elsewhere); each
rank gets a contiguous share of the voxels and of the pairs, and the whole reference image.
"""
import numpy as np
from scipy.spatial import cKDTree

from ..errors import InputError
from ..mesh.locate import TetLocator
from ..parallel import on_root
from .image import ImageMisfit
from .interpolation import PointInterpolation, split_points
from .pairs import LandmarkPairs

__all__ = ["DATA_TERMS", "ImageData", "image_term", "pair_term", "image_voxels"]

# Voxels located at once (the locator's buffers grow with it).
CHUNK = 1 << 19


class ImageData:
    """The two intensity images of an image term, as Volumes (already smoothed alike)."""

    def __init__(self, moving, reference):
        self.moving, self.reference = moving, reference


def image_voxels(mesh, volume, exclude, near=None, margin=0.0):
    """Rank 0: the moving voxels the image term takes: those whose centre lies in a
    tetrahedron of a region not in `exclude` and, with margin > 0, within `margin` (mm) of
    one of the points `near` (k, 3).  Returns (flat indices, their centres (k, 3),
    tetrahedron of each, barycentric coordinates (k, 4))."""
    locator = TetLocator(mesh.points, mesh.tets)
    tree = cKDTree(near) if margin > 0 else None
    box = volume.flat_in_box(mesh.points.min(axis=0), mesh.points.max(axis=0))
    flats, centres, cells, barys = [], [], [], []
    keep_region = ~np.isin(mesh.regions, np.asarray(sorted(exclude), dtype=mesh.regions.dtype))
    for s in range(0, len(box), CHUNK):
        flat = box[s:s + CHUNK]
        x = volume.centres(flat)
        cell, bary = locator.locate(x)
        ok = cell >= 0
        ok[ok] = keep_region[cell[ok]]
        if tree is not None:
            ok[ok] = np.isfinite(tree.query(x[ok], distance_upper_bound=margin)[0])
        flats.append(flat[ok])
        centres.append(x[ok])
        cells.append(cell[ok])
        barys.append(bary[ok])
    return np.concatenate(flats), np.concatenate(centres), np.concatenate(cells), np.concatenate(barys)


def image_term(comm, settings, mesh, lm, roles, nodes, images, log=print):
    """Collective: the ImageMisfit of `images` (ImageData on rank 0) over the moving voxels in
    the mesh, less the regions `image_exclude` (default: the organs) and the fixed labels,
    within settings.image_margin of the organs' surface nodes (nodes: setup.surface_roles'
    on rank 0)."""
    exclude = set(roles.organs if settings.image_exclude is None else settings.image_exclude)
    exclude |= set(settings.model.fixed_labels)
    near = None if comm.rank else mesh.points[np.unique(np.concatenate([n for n, _ in
                                                                      nodes["organ_nodes"].values()]))]

    def voxels():
        flat, X, cell, bary = image_voxels(mesh, images.moving, exclude, near, settings.image_margin)
        if len(flat) == 0:
            raise InputError("the image term has no voxel: no moving-image voxel lies in a meshed region that "
                             "`image_exclude` and the fixed labels leave within `image_margin` of the organs")
        M = images.moving.values.reshape(-1)[flat]
        return flat, [lm.new_of_old()[mesh.tets[cell]], bary, X, M,
                      np.arange(len(flat))]

    flat, parts = on_root(comm, voxels) or (None, None)
    nodes, bary, X, M, index = split_points(comm, parts)
    reference = comm.bcast(images.reference if comm.rank == 0 else None, root=0)
    interp = PointInterpolation(comm, lm, nodes, bary)
    grid = window = None
    if settings.image_metric == "lncc":
        shape, A = comm.bcast((images.moving.values.shape, images.moving.A) if comm.rank == 0 else None, root=0)
        grid = (shape, comm.bcast(flat, root=0), int(index[0]) if len(index) else 0)
        window = settings.image_window / np.linalg.norm(A, axis=0)
    term = ImageMisfit(comm, interp, X, M, reference, settings.image_weight, settings.image_metric, grid=grid,
                       window_voxels=window)
    log(f"taoreg: image term ({settings.image_metric}, weight {settings.image_weight:g} mm^2) over "
        f"{term.N} moving voxels" + (f" within {settings.image_margin:g} mm of the organs" if settings.image_margin > 0
                                     else ""))
    return term


def pair_term(comm, settings, mesh, lm, roles, nodes, pairs, log=print):
    """Collective: the LandmarkPairs of `pairs` ((X, Y) on rank 0: moving and reference
    points (k, 3)), each moving point located in the mesh; a point outside it is an error."""
    def located():
        X, Y = (np.asarray(p, dtype=np.float64).reshape(-1, 3) for p in pairs)
        if len(X) != len(Y) or len(X) == 0:
            raise InputError(f"landmark pairs: {len(X)} moving and {len(Y)} reference points (they pair in order, "
                             f"at least one)")
        cell, bary = TetLocator(mesh.points, mesh.tets).locate(X, eps=1e-8)
        out = np.flatnonzero(cell < 0)
        if len(out):
            raise InputError(f"landmark pair {out[0] + 1} (moving point {np.round(X[out[0]], 2).tolist()} mm) lies "
                             f"outside the moving mesh")
        return [lm.new_of_old()[mesh.tets[cell]], bary, X, Y]

    at, bary, X, Y = split_points(comm, on_root(comm, located))
    term = LandmarkPairs(comm, PointInterpolation(comm, lm, at, bary), X, Y, settings.pair_weight)
    log(f"taoreg: landmark-pair term: {term.count} pairs, weight {settings.pair_weight:g} each")
    return term


# The data terms beyond the surfaces, by the keyword of register_mesh that gives their input
# (rank 0; None: no such term), in the order they enter Phi; each factory is called as
# factory(comm, settings, mesh, lm, roles, nodes, data, log) and returns a DataTerm
# (taoreg.inverse.interfaces).
DATA_TERMS = {"images": image_term, "landmark_pairs": pair_term}
