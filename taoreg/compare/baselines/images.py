"""The images and fields the baselines share: the images they register (float32, a label
replaced by its mean, histogram-matched), the image pyramid and its per-axis shrink factors,
a displacement field resampled onto another grid, and the zero field (the identity baseline).

Images and fields are SimpleITK's, physical mm (LPS); fields in ITK's convention, on the
reference grid.  A filter's thread count is set on the filter (set_threads), never globally.
"""
import time

import numpy as np
import SimpleITK as sitk

from ...errors import InputError
from ...grid import check_image, check_same_grid


def zero_field(reference):
    """The zero displacement field (sitkVectorFloat64) on the grid of `reference`."""
    field = sitk.Image(reference.GetSize(), sitk.sitkVectorFloat64, 3)
    field.CopyInformation(reference)
    return field


def set_threads(obj, n):
    """obj (a SimpleITK filter or registration method) with n threads; n 0 or None: SimpleITK's
    global default, left untouched."""
    if n:  # 0/None: leave SimpleITK's global default
        obj.SetNumberOfThreads(int(n))
    return obj


def replace_label_by_mean(image, labels, label):
    """A copy of image (float32) whose voxels of `label` hold the mean intensity inside it."""
    check_image(image, "image", scalar=True)
    check_image(labels, "labels", scalar=True)
    check_same_grid(image, labels, "the image", "its label map")
    img = sitk.Cast(image, sitk.sitkFloat32)
    a = sitk.GetArrayFromImage(img)
    m = sitk.GetArrayViewFromImage(labels) == label
    if not m.any():
        raise InputError(f"label {label} is absent from the label map: nothing to replace")
    a[m] = a[m].mean(dtype=np.float64)
    out = sitk.GetImageFromArray(a)
    out.CopyInformation(image)
    return out


def prepare_images(reference_image, moving_image, reference_labels=None, moving_labels=None,
                   replace_label=None, histogram_match=True, histogram_levels=1024, match_points=7):
    """The images the baselines register: float32; with replace_label, that label's voxels set
    to its mean intensity in each image (replace_label_by_mean; both label maps required, each
    on its image's grid); with histogram_match, the moving image's intensities mapped onto the
    reference's (sitk.HistogramMatching, thresholded at the mean to leave out the background).
    Returns (reference, moving)."""
    check_image(reference_image, "reference_image", scalar=True)
    check_image(moving_image, "moving_image", scalar=True)
    fixed = sitk.Cast(reference_image, sitk.sitkFloat32)
    moving = sitk.Cast(moving_image, sitk.sitkFloat32)
    if replace_label is not None:
        if reference_labels is None or moving_labels is None:
            raise InputError("replace_label needs both reference_labels and moving_labels: the "
                             "label is replaced in both images")
        fixed = replace_label_by_mean(fixed, reference_labels, replace_label)
        moving = replace_label_by_mean(moving, moving_labels, replace_label)
    if histogram_match:
        moving = sitk.HistogramMatching(moving, fixed,
                                        numberOfHistogramLevels=int(histogram_levels),
                                        numberOfMatchPoints=int(match_points),
                                        thresholdAtMeanIntensity=True)
    return fixed, moving


def level_factors(image, factor):
    """Per-axis shrink factors for a nominal factor: along a coarse axis (spacing larger than
    the finest) proportionally less, so that coarse voxels are about isotropic (a 1x1x3 mm grid
    shrinks by (4, 4, 1) at level 4), and never below 4 voxels along an axis."""
    spacing = np.asarray(image.GetSpacing())
    size = np.asarray(image.GetSize())
    f = np.maximum(1, np.round(factor * spacing.min() / spacing)).astype(int)
    return np.minimum(f, np.maximum(1, size // 4))


def pyramid_image(image, factors):
    """Smooth (Gaussian sd of half a shrink factor, in voxels, the anti-aliasing of ITK's
    pyramids) and subsample; ShrinkImageFilter keeps the physical extent centred."""
    if (factors == 1).all():
        return image
    variance = [(0.5 * f * sp) ** 2 if f > 1 else 0.0
                for f, sp in zip(factors, image.GetSpacing())]
    smooth = sitk.DiscreteGaussian(image, variance=variance, maximumKernelWidth=64,
                                   useImageSpacing=True)
    return sitk.Shrink(smooth, [int(f) for f in factors])


def resample_field(field, grid, threads):
    """A displacement field linearly interpolated onto another grid; points past the field's
    buffer take the nearest value (not zero, which would tear the border)."""
    if (field.GetSize() == grid.GetSize() and np.allclose(field.GetSpacing(), grid.GetSpacing())
            and np.allclose(field.GetOrigin(), grid.GetOrigin())
            and np.allclose(field.GetDirection(), grid.GetDirection())):
        return field
    r = set_threads(sitk.ResampleImageFilter(), threads)
    r.SetReferenceImage(grid)
    r.SetInterpolator(sitk.sitkLinear)
    r.SetOutputPixelType(sitk.sitkVectorFloat64)
    r.SetUseNearestNeighborExtrapolator(True)
    return r.Execute(field)


def identity(reference):
    """The zero displacement field on the reference grid: the "rigid" baseline (bones already
    aligned by the preprocessing, soft tissue left where it is)."""
    t0 = time.perf_counter()
    check_image(reference, "reference", scalar=True)
    return zero_field(reference), time.perf_counter() - t0
