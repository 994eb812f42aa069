"""The slices report.png draws: an axis-aligned LPS display grid over the reference image,
and its slices in physical space, never by array index.

Conventions: coordinates are ITK's physical ones, in mm, LPS (x to the patient's left, y
posterior, z superior); the displacement field D lives on the reference grid and maps the
reference point y to the moving point y + D(y).  Each volume shown is resampled (SimpleITK;
linear for intensities and the field, nearest for labels) onto one slice of an axis-aligned
LPS grid (identity direction, the reference's spacing permuted to the axes it runs along)
that covers the reference image.  The picture therefore depends only on the anatomy, not on
how an image is stored: a NIfTI with a flipped direction matrix looks the same as its
identity-direction copy.  Only the slices drawn are resampled, so a clinical volume costs
no more than the demo's.  Panels follow the radiological convention:

- axial (constant z): the patient's right on the image's left, anterior at the top;
- coronal (constant y): superior at the top, right on the left;
- sagittal (constant x): superior at the top, anterior on the left.
"""
from dataclasses import dataclass

import numpy as np
import SimpleITK as sitk

from ..grid import direction_matrix, physical_bounds
from .metrics import jacobian_determinant

# plane: its normal axis, the LPS axes across (left to right) and up the panel, whether the
# vertical coordinate grows downwards, and the patient directions at the panel's left, right,
# top and bottom edges.  Horizontal coordinates always grow to the right: x (to the patient's
# left) in axial and coronal views puts the patient's right on the image's left, y (posterior)
# in sagittal views puts anterior on the left.
PLANES = {
    "axial": dict(normal=2, across=0, up=1, down=True, letters=("R", "L", "A", "P")),
    "coronal": dict(normal=1, across=0, up=2, down=False, letters=("R", "L", "S", "I")),
    "sagittal": dict(normal=0, across=1, up=2, down=False, letters=("A", "P", "S", "I")),
}
AXIS_NAMES = "xyz"


@dataclass(frozen=True)
class DisplayGrid:
    """An axis-aligned LPS grid (identity direction): voxel centres origin + spacing * index,
    index in [0, size) per axis (x, y, z)."""

    origin: np.ndarray
    spacing: np.ndarray
    size: np.ndarray


@dataclass(frozen=True)
class SlicePlane:
    """One slice of a DisplayGrid.  grid: that slice as an empty sitk.Image (the resampling
    target); position: its coordinate (mm) along the plane's normal; extent: the panel's
    (left, right, bottom, top) in mm, for imshow and contour with origin="upper"."""

    plane: str
    position: float
    extent: tuple
    grid: sitk.Image

    @property
    def title(self):
        return f"{self.plane} {AXIS_NAMES[PLANES[self.plane]['normal']]} = {self.position:.1f} mm"

    def thickness(self):
        return float(self.grid.GetSpacing()[PLANES[self.plane]["normal"]])

    def project(self, points):
        """Panel coordinates (horizontal, vertical; mm) of the points (k, 3) within one slice
        thickness of the plane."""
        p = PLANES[self.plane]
        points = np.asarray(points, dtype=float).reshape(-1, 3)
        near = np.abs(points[:, p["normal"]] - self.position) <= self.thickness()
        return points[near, p["across"]], points[near, p["up"]]


def display_grid(reference):
    """The axis-aligned LPS grid that covers the reference image's voxel centres, with the
    reference's spacing along the axes its index axes run along (the spacing itself when the
    direction is a permutation with signs, as NIfTI's flips are; the finest spacing on every
    axis for an oblique direction)."""
    R = np.abs(direction_matrix(reference))
    spacing = np.asarray(reference.GetSpacing(), dtype=float)
    along = np.argmax(R, axis=1)  # the index axis that runs along each physical axis
    spacing = spacing[along] if len(set(along.tolist())) == 3 else np.full(3, spacing.min())
    lo, hi = physical_bounds(reference)
    # the rounding keeps a permuted grid's voxel centres exactly on the reference's
    size = np.floor((hi - lo) / spacing + 0.5).astype(np.int64) + 1
    return DisplayGrid(origin=lo, spacing=spacing, size=size)


def slice_plane(grid, plane, point):
    """The slice of the display grid of the given plane nearest to the point (3,) (mm)."""
    p = PLANES[plane]
    n = p["normal"]
    k = int(np.clip(np.round((point[n] - grid.origin[n]) / grid.spacing[n]), 0, grid.size[n] - 1))
    size = grid.size.copy()
    size[n] = 1
    origin = grid.origin.copy()
    origin[n] += k * grid.spacing[n]
    target = sitk.Image([int(s) for s in size], sitk.sitkUInt8)
    target.SetOrigin(tuple(origin))
    target.SetSpacing(tuple(grid.spacing))  # identity direction: a new image's default
    edges = []
    for axis in (p["across"], p["up"]):
        first = grid.origin[axis] - grid.spacing[axis] / 2
        edges.append((first, first + grid.size[axis] * grid.spacing[axis]))
    (left, right), (low, high) = edges
    bottom, top = (high, low) if p["down"] else (low, high)
    return SlicePlane(plane, float(origin[n]), (left, right, bottom, top), target)


def _slab(sp, layers):
    """The slice's grid thickened to `layers` (odd) slices centred on it."""
    n = PLANES[sp.plane]["normal"]
    size = list(sp.grid.GetSize())
    size[n] = layers
    origin = np.array(sp.grid.GetOrigin())
    origin[n] -= (layers // 2) * sp.grid.GetSpacing()[n]
    slab = sitk.Image(size, sitk.sitkUInt8)
    slab.SetOrigin(tuple(origin))
    slab.SetSpacing(sp.grid.GetSpacing())
    return slab


def _panel_array(array, plane):
    """The middle slice along the plane's normal of an array [z, y, x, ...] of a display-grid
    image, as the panel shows it: row 0 at the top, column 0 at the left."""
    p = PLANES[plane]
    # numpy's axes are (z, y, x): physical axis a is numpy axis 2 - a
    a = np.moveaxis(array, [2 - p["normal"], 2 - p["up"], 2 - p["across"]], [0, 1, 2])
    a = a[a.shape[0] // 2]
    return a if p["down"] else a[::-1]


def sample(image, sp, labels=False):
    """The image on the slice, as the panel shows it (row 0 at the top): nearest neighbour and
    0 outside for labels, else linear, float32, and NaN outside the image (drawn as the
    background).  The image's own direction matrix is honoured by SimpleITK."""
    if labels:
        out = sitk.Resample(image, sp.grid, sitk.Transform(), sitk.sitkNearestNeighbor, 0)
    else:
        out = sitk.Resample(image, sp.grid, sitk.Transform(), sitk.sitkLinear, float("nan"), sitk.sitkFloat32)
    return _panel_array(sitk.GetArrayFromImage(out), sp.plane)


def field_slices(field, sp):
    """|D| (mm) and det(I + grad D) of the displacement field on the slice.  The field is
    resampled on a slab of three slices, so that metrics.jacobian_determinant has its
    derivatives along the normal too; outside the field's grid D is 0 (det 1), as ITK takes it."""
    slab = sitk.Resample(field, _slab(sp, 3), sitk.Transform(), sitk.sitkLinear, 0.0, sitk.sitkVectorFloat64)
    magnitude = np.linalg.norm(_panel_array(sitk.GetArrayViewFromImage(slab), sp.plane), axis=-1)
    det = _panel_array(sitk.GetArrayFromImage(jacobian_determinant(slab)), sp.plane)
    return magnitude, det


def organ_centre(labels, organ):
    """The physical centroid (mm) of the organ in the label image; the centre of the image's
    box when the organ is absent."""
    stats = sitk.LabelShapeStatisticsImageFilter()
    stats.ComputePerimeterOff()  # not needed, and the slowest part on a clinical volume
    stats.Execute(labels)
    if organ in stats.GetLabels():
        return np.array(stats.GetCentroid(organ))
    lo, hi = physical_bounds(labels)
    return (lo + hi) / 2
