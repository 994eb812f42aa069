"""Displacement fields of a mesh deformation, warps of images through them, carried points.

The displacement field written for a registration follows ITK's resampling convention: it
lives on the reference (fixed) image grid and maps each reference point y to the moving
point y + D(y) whose intensity it receives, so that sitk.Resample of the moving image with
sitk.DisplacementFieldTransform(D) gives the moving image registered onto the reference.
Its inverse lives on the moving grid and is the FE map itself: x -> x + u(x) (moving ->
reference), for carrying moving points and resampling the reference onto the moving grid.

Beyond the (deformed) mesh there is no simulation.  There, outside="extend" (the default)
gives each voxel the displacement of the nearest voxel inside, so the field is continuous
at the mesh's edge; outside="identity" gives 0 (a jump where the edge moved).  Either way
the mask of the voxels the simulation covers is returned, to be written beside the field.
"""
import numpy as np
import SimpleITK as sitk
from scipy import ndimage

from ..errors import InputError
from ..mesh.locate import TetLocator
from ..grid import voxel_centres
from .io import check_geometry
from .inputs import INTERPOLATORS as INTERPOLATOR_NAMES
from .inputs import OUTSIDE_MESH

# Voxels handled at once when building fields.
CHUNK = 1 << 20


def _check_mesh_arrays(points, tets, U):
    points = np.asarray(points, dtype=np.float64)
    tets = np.asarray(tets, dtype=np.int64)
    U = np.asarray(U, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or U.shape != points.shape:
        raise ValueError(f"points {points.shape} and displacements {U.shape} must both be (n, 3)")
    if tets.ndim != 2 or tets.shape[1] != 4:
        raise ValueError(f"tets must have shape (m, 4), got {tets.shape}")
    return points, tets, U


def displacement_field(reference_image, points, tets, U, chunk=CHUNK, outside=OUTSIDE_MESH[0]):
    """The ITK displacement field of a mesh deformation, on the reference image's grid.

    The mesh (points, tets) is the moving anatomy; U (n, 3) moves its nodes onto the
    reference.  For each reference voxel centre y the deformed mesh (points + U) is searched
    for the tetrahedron holding y; the barycentric pre-image of y in the undeformed mesh is
    x = sum(bary * points[tet]), and D(y) = x - y, so that TransformPoint(y) = x in ITK's
    resampling convention.  Where the deformed mesh folds over itself, the tetrahedron
    holding y most deeply is used.  Voxels outside the deformed mesh: see `outside` in the
    module's docstring.

    Returns (field image of sitk.sitkVectorFloat64, same origin/spacing/direction as the
    reference; fraction of the voxels inside the deformed mesh; the mask of those voxels,
    a sitkUInt8 image, 1 inside).
    """
    points, tets, U = _check_mesh_arrays(points, tets, U)
    check_geometry(reference_image, "reference image")
    locator = TetLocator(points + U, tets)

    def pre_image_minus_y(y):
        cell, bary = locator.locate(y)
        return locator.interpolate(points, cell, bary, fill=np.nan) - y, cell >= 0

    return _sample(reference_image, pre_image_minus_y, chunk, outside)


def inverse_displacement_field(moving_image, points, tets, U, chunk=CHUNK, outside=OUTSIDE_MESH[0]):
    """The FE map as an ITK displacement field on the moving image's grid: u(x) at each
    moving voxel centre x, interpolated linearly in the undeformed mesh (the exact inverse
    of displacement_field's map where both are inside the mesh), so that TransformPoint(x)
    = x + u(x) carries a moving point to the reference.  Returns what displacement_field
    does, for the moving grid."""
    points, tets, U = _check_mesh_arrays(points, tets, U)
    check_geometry(moving_image, "moving image")
    locator = TetLocator(points, tets)

    def u_at(x):
        cell, bary = locator.locate(x)
        return locator.interpolate(U, cell, bary, fill=np.nan), cell >= 0

    return _sample(moving_image, u_at, chunk, outside)


def _sample(image, displacement_at, chunk, outside):
    """A displacement field on image's grid from displacement_at(voxel centres) ->
    (displacements, inside), chunk voxels at a time, filled beyond the mesh as `outside`
    says; returns (field, fraction inside, mask)."""
    if outside not in OUTSIDE_MESH:
        raise InputError(f"`outside_mesh` must be one of {', '.join(OUTSIDE_MESH)}, not {outside!r}")
    nx, ny, nz = image.GetSize()
    total = nx * ny * nz
    field = np.empty((total, 3))
    hit = np.empty(total, dtype=bool)
    ybuf = np.empty((min(chunk, total), 3))
    for s in range(0, total, chunk):
        e = min(s + chunk, total)
        field[s:e], hit[s:e] = displacement_at(voxel_centres(image, s, e, out=ybuf))
    field[~hit] = 0.0
    field = field.reshape(nz, ny, nx, 3)
    hit = hit.reshape(nz, ny, nx)
    if outside == "extend" and hit.any() and not hit.all():
        _extend_nearest(field, hit, image.GetSpacing())
    out = sitk.GetImageFromArray(field, isVector=True)
    del field
    out.CopyInformation(image)
    mask = sitk.GetImageFromArray(hit.astype(np.uint8))
    mask.CopyInformation(image)
    return out, float(hit.mean()), mask


def _extend_nearest(field, hit, spacing):
    """In place: each voxel outside the mesh takes the field of the nearest voxel inside (in
    mm: the directions are orthonormal, so distances in index space scaled by the spacing
    are physical)."""
    index = ndimage.distance_transform_edt(~hit, sampling=spacing[::-1], return_distances=False,
                                           return_indices=True)
    flat = field.reshape(-1, 3)
    # a slice at a time, so that the copies are of one slice's outer voxels; the sources are
    # inside voxels, which no step writes
    for z in range(hit.shape[0]):
        out = ~hit[z]
        if out.any():
            field[z][out] = flat[np.ravel_multi_index((index[0, z][out], index[1, z][out], index[2, z][out]),
                                                      hit.shape)]


INTERPOLATORS = dict(zip(INTERPOLATOR_NAMES, (sitk.sitkLinear, sitk.sitkNearestNeighbor, sitk.sitkBSpline)))


def warp(moving_image, field_image, interpolator="linear", default=0):
    """The moving image resampled on the field's grid through the displacement field.

    "nearest" keeps the pixel type (labels stay labels); "linear" and "bspline" (cubic)
    keep floating types and give 32-bit floats for integer images.  Points mapped outside
    the moving image get `default`."""
    if interpolator not in INTERPOLATORS:
        raise InputError(f"unknown interpolator '{interpolator}' (use {', '.join(INTERPOLATORS)})")
    # DisplacementFieldTransform takes the image it is given and leaves it empty: give it
    # a copy (SimpleITK copies are shared until written, so this costs nothing).
    field = sitk.Image(field_image)
    if field.GetPixelID() != sitk.sitkVectorFloat64:
        field = sitk.Cast(field, sitk.sitkVectorFloat64)
    transform = sitk.DisplacementFieldTransform(field)
    pixel = moving_image.GetPixelID()
    if interpolator != "nearest" and pixel not in (sitk.sitkFloat32, sitk.sitkFloat64,
                                                  sitk.sitkVectorFloat32, sitk.sitkVectorFloat64):
        pixel = sitk.sitkFloat32 if moving_image.GetNumberOfComponentsPerPixel() == 1 \
            else sitk.sitkVectorFloat32
    return sitk.Resample(moving_image, field_image, transform, INTERPOLATORS[interpolator],
                         float(default), pixel)


def fill_value(image, default=None):
    """The value warp() gives points mapped outside image: default, or, when it is None, the
    image's minimum (its background: -1024 HU in a CT, 0 in most MR images)."""
    if default is not None:
        return float(default)
    return float(sitk.GetArrayViewFromImage(image).min())


def transport_points(points_moving, mesh_points, tets, U):
    """Moving-space points carried by the mesh deformation: x + u(x), with u interpolated
    linearly in the undeformed mesh.  Returns (moved (k, 3), outside (k,) bool); points
    outside the mesh keep u = 0."""
    mesh_points, tets, U = _check_mesh_arrays(mesh_points, tets, U)
    p = np.asarray(points_moving, dtype=np.float64).reshape(-1, 3)
    locator = TetLocator(mesh_points, tets)
    cell, bary = locator.locate(p)
    u = locator.interpolate(U, cell, bary, fill=0.0)
    return p + u, cell < 0
