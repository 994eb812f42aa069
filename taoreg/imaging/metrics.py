"""Evaluation of a registration given as a dense displacement field.

Convention (ITK's, the one of sitk.Resample): a field D is an sitk.Image of
sitkVectorFloat64 pixels on the reference (fixed) grid, and the reference point y maps to the
moving point y + D(y).  Coordinates are physical, in mm (LPS), so everything here honours the
images' spacing (which may be anisotropic) and direction (which may be any rotation).

- transform_points / landmark_errors: reference landmarks mapped to moving space and compared
  with the corresponding moving landmarks (the target registration error of Lee et al.'s
  Table 1).
- dense_error: |D - D_true| over a mask, for phantoms whose true field is known.
- dice / surface_distances / warp_labels: overlap and surface distance of label maps.
- jacobian_stats: determinant of the Jacobian of y -> y + D(y), and how much of it folds.
"""
import numpy as np
import SimpleITK as sitk

from ..errors import InputError
from .fields import warp
from ..grid import check_image, check_same_grid, direction_matrix

__all__ = ["transform_points", "landmark_errors", "dense_error", "dice", "surface_distances",
           "organ_overlaps", "warp_labels", "jacobian_determinant", "jacobian_stats"]


# --- checks -------------------------------------------------------------------------------

def _check_field(field, what="displacement field"):
    check_image(field, what)
    if field.GetPixelID() != sitk.sitkVectorFloat64 or field.GetNumberOfComponentsPerPixel() != 3:
        raise InputError(f"{what} must have 3-component sitkVectorFloat64 pixels, got "
                         f"{field.GetPixelIDTypeAsString()} with "
                         f"{field.GetNumberOfComponentsPerPixel()} components")


def _check_labels(labels, what):
    check_image(labels, what)
    if labels.GetNumberOfComponentsPerPixel() != 1 or "float" in labels.GetPixelIDTypeAsString():
        raise InputError(f"{what} must be a scalar integer label image, got "
                         f"{labels.GetPixelIDTypeAsString()}")


def _points(points, what):
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(f"{what} must be an array of shape (k, 3), got shape {p.shape}")
    if not np.isfinite(p).all():
        row = int(np.flatnonzero(~np.isfinite(p).all(axis=1))[0])
        raise InputError(f"{what} has non-finite coordinates (row {row})")
    return p


def _continuous_index(image, points):
    """Continuous (i, j, k) indices of physical points: p = origin + R diag(spacing) index."""
    R = direction_matrix(image)
    return ((points - np.asarray(image.GetOrigin())) @ R) / np.asarray(image.GetSpacing())


def _copy_transform(field):
    """A DisplacementFieldTransform of a copy of the field: the transform takes ownership of the
    image it is given (the image is left empty), which must not happen to the caller's field."""
    return sitk.DisplacementFieldTransform(sitk.Image(field))


# --- landmarks ----------------------------------------------------------------------------

def transform_points(field, points):
    """Map reference-space points (k, 3) to moving space: y -> y + D(y), D linearly interpolated.

    It uses sitk.DisplacementFieldTransform so that points move exactly as ITK moves them when it
    resamples with this field.  ITK leaves a point outside the field's buffer (continuous index
    outside [-0.5, size - 0.5] on some axis) unmoved, silently; here such a point is an error,
    since its error would be meaningless.
    """
    _check_field(field)
    p = _points(points, "points")
    cidx = _continuous_index(field, p)
    size = np.asarray(field.GetSize())
    # a small slack so that points exactly on the half-voxel border are accepted
    outside = ((cidx < -0.5 - 1e-9) | (cidx > size - 0.5 + 1e-9)).any(axis=1)
    if outside.any():
        i = int(np.flatnonzero(outside)[0])
        raise InputError(f"{int(outside.sum())} of {len(p)} points lie outside the displacement "
                         f"field's grid, e.g. point {i} at {tuple(np.round(p[i], 3))} mm")
    tx = _copy_transform(field)
    # one call per point: SimpleITK has no batched TransformPoint; landmarks are few
    return np.array([tx.TransformPoint(q) for q in p.tolist()], dtype=float).reshape(-1, 3)


def landmark_errors(field, reference_points, moving_points):
    """Per-landmark error |T(y_ref) - x_moving| in mm, T(y) = y + D(y)."""
    y = _points(reference_points, "reference_points")
    x = _points(moving_points, "moving_points")
    if y.shape != x.shape:
        raise InputError(f"reference_points {y.shape} and moving_points {x.shape} must pair up")
    return np.linalg.norm(transform_points(field, y) - x, axis=1)


# --- dense fields -------------------------------------------------------------------------

def point_error_summary(moving, moved, reference):
    """Distances (mm) of the moving and of the carried points to the reference ones (the
    same landmarks, in order): the count, and the mean, RMS and max before and after."""
    def stats(d):
        return dict(mean=float(d.mean()), rms=float(np.sqrt((d ** 2).mean())), max=float(d.max()))

    before = np.linalg.norm(np.asarray(moving) - reference, axis=1)
    after = np.linalg.norm(np.asarray(moved) - reference, axis=1)
    return dict(count=len(after), before=stats(before), after=stats(after))


def dense_error(field, true_field, mask_image):
    """mean, rms and max of |D - D_true| (mm) over the non-zero voxels of mask_image.

    All three images must share one grid (the reference grid, e.g. the reference prostate as
    mask): the error is compared voxel by voxel, without interpolation.
    """
    _check_field(field)
    _check_field(true_field, "true displacement field")
    check_image(mask_image, "mask")
    check_same_grid(field, true_field, "displacement field", "true displacement field")
    check_same_grid(field, mask_image, "displacement field", "mask")
    m = sitk.GetArrayViewFromImage(mask_image) != 0
    if not m.any():
        raise InputError("the mask is empty: no voxel to measure the dense error on")
    diff = sitk.GetArrayViewFromImage(field)[m] - sitk.GetArrayViewFromImage(true_field)[m]
    e = np.linalg.norm(diff, axis=1)
    return {"mean": float(e.mean()), "rms": float(np.sqrt(np.mean(e * e))),
            "max": float(e.max()), "voxels": int(e.size)}


# --- label maps ---------------------------------------------------------------------------

def _label_masks(a_labels, b_labels, label):
    _check_labels(a_labels, "a_labels")
    _check_labels(b_labels, "b_labels")
    check_same_grid(a_labels, b_labels, "a_labels", "b_labels")
    a = sitk.GetArrayViewFromImage(a_labels) == label
    b = sitk.GetArrayViewFromImage(b_labels) == label
    return a, b


def dice(a_labels, b_labels, label):
    """Dice overlap 2|A & B| / (|A| + |B|) of one label, by voxel counts (same grid)."""
    a, b = _label_masks(a_labels, b_labels, label)
    na, nb = int(a.sum()), int(b.sum())
    if na + nb == 0:
        raise InputError(f"label {label} is in neither image: Dice is undefined")
    return 2.0 * int(np.count_nonzero(a & b)) / (na + nb)


def surface_distances(a_labels, b_labels, label):
    """Symmetric surface distance (mm) between the surfaces of one label in two label maps.

    Each surface is the set of the label's border voxels (sitk.LabelContour, face
    connectivity).  The distance from a border voxel of A to the surface of B is the exact
    Euclidean distance (mm, with the spacing; the direction, a rotation, does not change
    distances) to the nearest border voxel centre of B: the signed Maurer distance map of B's
    contour, clipped at 0.  Not the map of B itself: inside an object ITK's map measures to a
    different contour than outside (up to a diagonal voxel off), while outside the contour
    voxels it is exact, and the clip zeroes the contour's own thick spots.  The distances from
    A to B and from B to A are pooled: mean, rms, 95th percentile (p95) and max.
    """
    a, b = _label_masks(a_labels, b_labels, label)
    if not a.any() or not b.any():
        which = "a_labels" if not a.any() else "b_labels"
        raise InputError(f"label {label} is absent from {which}: no surface to measure")
    contours, dists = [], []
    for img in (a_labels, b_labels):
        contour = sitk.LabelContour(sitk.Equal(img, label), fullyConnected=False)
        dist = sitk.SignedMaurerDistanceMap(contour, insideIsPositive=False, squaredDistance=False,
                                            useImageSpacing=True)
        # GetArrayFromImage, not a view: a view does not keep its (temporary) image alive
        contours.append(sitk.GetArrayFromImage(contour) != 0)
        dists.append(np.maximum(sitk.GetArrayFromImage(dist), 0.0))
    d = np.concatenate([dists[1][contours[0]], dists[0][contours[1]]]).astype(float)
    return {"mean": float(d.mean()), "rms": float(np.sqrt(np.mean(d * d))),
            "p95": float(np.percentile(d, 95)), "max": float(d.max())}


def organ_overlaps(organs, before, after, reference):
    """Dice and symmetric surface distances (mean, RMS, p95) of each organ against the
    reference labels, before (`before`: the moving labels on the reference grid) and after
    (`after`: the warped moving labels): {str(organ): {dice_before, dice_after, ...}}."""
    out = {}
    for organ in organs:
        b = surface_distances(before, reference, organ)
        a = surface_distances(after, reference, organ)
        out[str(organ)] = dict(
            dice_before=dice(before, reference, organ), dice_after=dice(after, reference, organ),
            surface_mean_mm_before=b["mean"], surface_rms_mm_before=b["rms"], surface_p95_mm_before=b["p95"],
            surface_mean_mm_after=a["mean"], surface_rms_mm_after=a["rms"], surface_p95_mm_after=a["p95"])
    return out


def warp_labels(moving_labels, field):
    """The moving label map pulled back to the reference grid: L_ref(y) = L_moving(y + D(y)).

    Nearest neighbour, so that labels stay labels; voxels mapped outside the moving image get 0.
    """
    _check_labels(moving_labels, "moving_labels")
    _check_field(field)
    return warp(moving_labels, field, "nearest", default=0)


# --- Jacobian -----------------------------------------------------------------------------

def jacobian_determinant(field):
    """det(I + dD/dy) on the field's grid, as an sitk.Image (Float64).

    Computed with numpy central differences (one-sided at the borders, exact for affine
    fields) along the index axes, with the vectors expressed in the grid's axes (R^T d): the
    gradient is then R^T G R, of the same determinant as the physical gradient G.  (ITK's
    DisplacementFieldJacobianDeterminant ignores the direction, halves the derivative on the
    border layer, and gave run-to-run differences at a few voxels in our tests.)
    """
    _check_field(field)
    if min(field.GetSize()) < 2:
        raise InputError(f"the displacement field needs at least 2 voxels along each axis for a "
                         f"Jacobian, got size {field.GetSize()}")
    R = direction_matrix(field)
    sx, sy, sz = field.GetSpacing()
    d = sitk.GetArrayViewFromImage(field) @ R  # [z, y, x, component along grid axis]
    # J[..., i, j] = d(component i)/d(grid axis j); numpy's axes are (z, y, x) = (2, 1, 0)
    J = np.empty(d.shape[:3] + (3, 3))
    for axis, (j, h) in enumerate(((2, sz), (1, sy), (0, sx))):
        J[..., :, j] = np.gradient(d, h, axis=axis, edge_order=1)
    J[..., [0, 1, 2], [0, 1, 2]] += 1.0
    det = sitk.GetImageFromArray(np.linalg.det(J))
    det.CopyInformation(field)
    return det


def jacobian_stats(field, mask=None):
    """min, max and mean of det(I + dD/dy), the Jacobian determinant of the map y -> y + D(y)
    (1 where the field is locally a translation), and the fraction of voxels where it is <= 0
    (the map folds there).  Over the mask's non-zero voxels if a mask is given (same grid)."""
    det = sitk.GetArrayFromImage(jacobian_determinant(field))  # a copy: the image is temporary
    if mask is not None:
        check_image(mask, "mask")
        check_same_grid(field, mask, "displacement field", "mask")
        m = sitk.GetArrayViewFromImage(mask) != 0
        if not m.any():
            raise InputError("the mask is empty: no voxel for the Jacobian statistics")
        det = det[m]
    det = np.asarray(det).ravel()
    return {"min_det": float(det.min()), "max_det": float(det.max()), "mean_det": float(det.mean()),
            "folded_fraction": float(np.count_nonzero(det <= 0) / det.size)}
