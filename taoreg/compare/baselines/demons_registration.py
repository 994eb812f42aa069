"""Multi-resolution Demons (SimpleITK's diffeomorphic, or fast symmetric forces, Demons) on
an explicit image pyramid of about isotropic coarse voxels: demons() and its levels.

The field is on the reference grid, sitkVectorFloat64, ITK's convention (y -> y + D(y), mm).
"""
import time

import numpy as np
import SimpleITK as sitk

from ...errors import InputError
from .defaults import check_levels, settings
from .images import level_factors, prepare_images, pyramid_image, resample_field, set_threads, zero_field


def demons(reference_image, moving_image, moving_labels=None, replace_label=None,
           reference_labels=None, levels=None, iterations=None, smoothing_sigma=None,
           report=None, **options):
    """Multi-resolution Demons from the moving to the reference image.

    The moving image is resampled onto the reference grid (after the optional label
    replacement and histogram matching), both are smoothed and shrunk per level (see
    level_factors: about isotropic coarse voxels), and the field of each level, linearly
    upsampled, starts the next.  The Demons field smoothing sd is smoothing_sigma (mm) times the
    level's nominal factor.  Other settings (variant, max_rms_error, max_step_length,
    histogram_match, histogram_levels, match_points, threads) as keyword options; defaults and
    their reasons in DEFAULTS["demons"].  Returns (field, seconds).
    """
    t0 = time.perf_counter()
    given = {k: v for k, v in dict(levels=levels, iterations=iterations,
                                   smoothing_sigma=smoothing_sigma).items() if v is not None}
    s = _demons_settings(given, options, replace_label)
    lv, its = s["levels"], s["iterations"]
    fixed, moving = prepare_images(reference_image, moving_image, reference_labels, moving_labels,
                                   replace_label, s["histogram_match"], s["histogram_levels"],
                                   s["match_points"])
    # one grid for both: the level images then correspond voxel by voxel
    moving = sitk.Resample(moving, fixed, sitk.Transform(), sitk.sitkLinear,
                           float(np.mean(sitk.GetArrayViewFromImage(moving))), sitk.sitkFloat32)

    levels_report = []
    field = None
    for factor, n_iter in zip(lv, its):
        field, level = _demons_level(fixed, moving, field, factor, n_iter, s)
        levels_report.append(level)
    field = sitk.Cast(resample_field(field, fixed, s["threads"]), sitk.sitkVectorFloat64)
    field.CopyInformation(reference_image)  # exactly the reference's header, not a rounded one
    seconds = time.perf_counter() - t0
    if report is not None:
        report.update(method="demons", settings=s, levels=levels_report, seconds=seconds)
    return field, seconds


def _demons_settings(given, options, replace_label):
    """The settings of a Demons run, checked (see DEFAULTS["demons"])."""
    s = settings("demons", **given, **options)
    s["levels"], s["iterations"] = check_levels(s["levels"], s["iterations"])
    if s["variant"] not in ("diffeomorphic", "fast_symmetric"):
        raise InputError(f"Demons variant must be 'diffeomorphic' or 'fast_symmetric', got "
                         f"{s['variant']!r}")
    if not s["smoothing_sigma"] > 0:
        raise InputError(f"smoothing_sigma must be > 0 (mm), got {s['smoothing_sigma']}")
    s["replace_label"] = replace_label
    return s


def _demons_level(fixed, moving, field, factor, n_iter, s):
    """One level of the Demons pyramid, from the field of the previous level (None: zero):
    (its field, its record)."""
    t_level = time.perf_counter()
    f = level_factors(fixed, factor)
    fixed_l, moving_l = pyramid_image(fixed, f), pyramid_image(moving, f)
    init = zero_field(fixed_l) if field is None else resample_field(field, fixed_l, s["threads"])
    if s["variant"] == "diffeomorphic":
        flt = sitk.DiffeomorphicDemonsRegistrationFilter()
        # symmetric (ESM) forces: the average of fixed and warped-moving gradients, which
        # converges faster and more evenly than either alone
        flt.SetUseGradientType(flt.Symmetric)
    else:
        flt = sitk.FastSymmetricForcesDemonsRegistrationFilter()
    set_threads(flt, s["threads"])
    flt.SetNumberOfIterations(n_iter)
    flt.SetUseImageSpacing(True)  # sd and steps in mm, not voxels
    flt.SetSmoothDisplacementField(True)
    flt.SetStandardDeviations([float(s["smoothing_sigma"] * factor)] * 3)
    flt.SetMaximumRMSError(float(s["max_rms_error"]))
    flt.SetMaximumUpdateStepLength(float(s["max_step_length"]))
    field = flt.Execute(fixed_l, moving_l, init) if n_iter > 0 else init
    return field, {"factor": factor, "shrink": tuple(int(x) for x in f), "size": fixed_l.GetSize(),
                   "iterations": int(flt.GetElapsedIterations()), "metric": float(flt.GetMetric()),
                   "rms_change": float(flt.GetRMSChange()), "seconds": time.perf_counter() - t_level}
