"""Displacement fields of a mesh deformation, warps of images through them, carried points.

The displacement field written for a registration follows ITK's resampling convention: it
lives on the reference (fixed) image grid and maps each reference point y to the moving
point y + D(y) whose intensity it receives, so that sitk.Resample of the moving image with
sitk.DisplacementFieldTransform(D) gives the moving image registered onto the reference.
"""
import numpy as np
import SimpleITK as sitk

from ..errors import InputError
from ..mesh.locate import TetLocator
from .grid import voxel_centres
from .io import check_geometry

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


def displacement_field(reference_image, points, tets, U, chunk=CHUNK):
    """The ITK displacement field of a mesh deformation, on the reference image's grid.

    The mesh (points, tets) is the moving anatomy; U (n, 3) moves its nodes onto the
    reference.  For each reference voxel centre y the deformed mesh (points + U) is searched
    for the tetrahedron holding y; the barycentric pre-image of y in the undeformed mesh is
    x = sum(bary * points[tet]), and D(y) = x - y, so that TransformPoint(y) = x in ITK's
    resampling convention.  Voxels outside the deformed mesh get D = 0 (the identity: the
    moving image is taken as is there).  Where the deformed mesh folds over itself, the
    tetrahedron holding y most deeply is used.

    Returns (field image of sitk.sitkVectorFloat64, same origin/spacing/direction as the
    reference; fraction of the voxels inside the deformed mesh).
    """
    points, tets, U = _check_mesh_arrays(points, tets, U)
    check_geometry(reference_image, "reference image")
    locator = TetLocator(points + U, tets)
    nx, ny, nz = reference_image.GetSize()
    total = nx * ny * nz
    field = np.empty((total, 3))
    ybuf = np.empty((min(chunk, total), 3))
    inside = 0
    for s in range(0, total, chunk):
        e = min(s + chunk, total)
        y = voxel_centres(reference_image, s, e, out=ybuf)
        cell, bary = locator.locate(y)
        x = locator.interpolate(points, cell, bary, fill=np.nan)
        hit = cell >= 0
        inside += int(hit.sum())
        d = field[s:e]
        np.subtract(x, y, out=d)
        d[~hit] = 0.0
    image = sitk.GetImageFromArray(field.reshape(nz, ny, nx, 3), isVector=True)
    del field
    image.CopyInformation(reference_image)
    return image, inside / total


INTERPOLATORS = {"linear": sitk.sitkLinear, "nearest": sitk.sitkNearestNeighbor}


def warp(moving_image, field_image, interpolator="linear", default=0):
    """The moving image resampled on the field's grid through the displacement field.

    "nearest" keeps the pixel type (labels stay labels); "linear" keeps floating types and
    gives 32-bit floats for integer images.  Points mapped outside the moving image get
    `default`."""
    if interpolator not in INTERPOLATORS:
        raise InputError(f"unknown interpolator '{interpolator}' (use linear or nearest)")
    # DisplacementFieldTransform takes the image it is given and leaves it empty: give it
    # a copy (SimpleITK copies are shared until written, so this costs nothing).
    field = sitk.Image(field_image)
    if field.GetPixelID() != sitk.sitkVectorFloat64:
        field = sitk.Cast(field, sitk.sitkVectorFloat64)
    transform = sitk.DisplacementFieldTransform(field)
    pixel = moving_image.GetPixelID()
    if interpolator == "linear" and pixel not in (sitk.sitkFloat32, sitk.sitkFloat64,
                                                  sitk.sitkVectorFloat32, sitk.sitkVectorFloat64):
        pixel = sitk.sitkFloat32 if moving_image.GetNumberOfComponentsPerPixel() == 1 \
            else sitk.sitkVectorFloat32
    return sitk.Resample(moving_image, field_image, transform, INTERPOLATORS[interpolator],
                         float(default), pixel)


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
