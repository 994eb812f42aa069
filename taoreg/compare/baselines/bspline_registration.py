"""Cubic B-spline free-form deformation optimized by SimpleITK's ImageRegistrationMethod:
bspline(), the registration method it sets up and its per-level record.

The field is the optimized transform sampled on the reference grid (T(y) - y: ITK's
convention, mm), sitkVectorFloat64.
"""
import time

import numpy as np
import SimpleITK as sitk

from ...errors import InputError
from .defaults import check_levels, settings
from .images import prepare_images, set_threads


def bspline(reference_image, moving_image, mesh_size_mm=None, levels=None, iterations=None,
            moving_labels=None, replace_label=None, reference_labels=None, report=None,
            **options):
    """Cubic B-spline free-form registration of the moving to the reference image.

    The control grid covers the reference image (sitk.BSplineTransformInitializer) with about
    mesh_size_mm between control points along each axis; the image pyramid is ITK's
    (SetShrinkFactorsPerLevel, SetSmoothingSigmasPerLevel in voxels).  The optimized
    transform is sampled on the reference grid with sitk.TransformToDisplacementField, which
    gives T(y) - y at each voxel: exactly the ITK field convention.  Other settings (metric:
    "mean_squares" or "mattes", optimizer: "lbfgsb" or "gradient_descent", smoothing_sigmas,
    max_samples, seed, threads, ...) as keyword options; defaults and reasons in
    DEFAULTS["bspline"].  replace_label works as in demons.  Returns (field, seconds).
    """
    t0 = time.perf_counter()
    given = {k: v for k, v in dict(mesh_size_mm=mesh_size_mm, levels=levels,
                                   iterations=iterations).items() if v is not None}
    s = _bspline_settings(given, options, replace_label)
    fixed, moving = prepare_images(reference_image, moving_image, reference_labels, moving_labels,
                                   replace_label, s["histogram_match"], s["histogram_levels"],
                                   s["match_points"])
    extent = np.asarray(fixed.GetSize()) * np.asarray(fixed.GetSpacing())
    mesh = [int(m) for m in np.maximum(1, np.round(extent / s["mesh_size_mm"]))]
    s["mesh"] = tuple(mesh)
    tx = sitk.BSplineTransformInitializer(fixed, mesh, 3)
    reg = _bspline_method(fixed, tx, s)

    # per-level record: metric values from the iteration events, times from the level events
    values, starts = [], []
    reg.AddCommand(sitk.sitkIterationEvent,
                   lambda: values.append((reg.GetCurrentLevel(), reg.GetOptimizerIteration(),
                                          reg.GetMetricValue())))
    reg.AddCommand(sitk.sitkMultiResolutionIterationEvent,
                   lambda: starts.append(time.perf_counter()))
    try:
        reg.Execute(fixed, moving)
    except RuntimeError as e:
        last = str(e).strip().splitlines()[-1] if str(e).strip() else type(e).__name__
        raise InputError(f"B-spline registration failed: {last}") from e
    starts.append(time.perf_counter())
    field = sitk.TransformToDisplacementField(tx, sitk.sitkVectorFloat64, fixed.GetSize(),
                                              fixed.GetOrigin(), fixed.GetSpacing(),
                                              fixed.GetDirection())
    field.CopyInformation(reference_image)
    seconds = time.perf_counter() - t0
    if report is not None:
        report.update(method="bspline", settings=s, levels=_bspline_levels(s["levels"], values, starts),
                      seconds=seconds, stop=reg.GetOptimizerStopConditionDescription(),
                      final_metric=float(reg.GetMetricValue()))
    return field, seconds


def _bspline_settings(given, options, replace_label):
    """The settings of a B-spline run, checked, with the smoothing per level filled in."""
    s = settings("bspline", **given, **options)
    lv, _ = check_levels(s["levels"])
    s["levels"] = lv
    sigmas = s["smoothing_sigmas"]
    if sigmas is None:
        sigmas = tuple(0.5 * f if f > 1 else 0.0 for f in lv)
    sigmas = tuple(float(x) for x in sigmas)
    if len(sigmas) != len(lv):
        raise InputError(f"smoothing_sigmas needs one value per level ({len(lv)}), got {sigmas}")
    s["smoothing_sigmas"] = sigmas
    if not s["mesh_size_mm"] > 0:
        raise InputError(f"mesh_size_mm must be > 0, got {s['mesh_size_mm']}")
    if s["max_samples"] is not None and not s["max_samples"] >= 1:
        raise InputError(f"max_samples must be >= 1 or None, got {s['max_samples']}")
    s["replace_label"] = replace_label
    return s


def _bspline_method(fixed, tx, s):
    """SimpleITK's registration method of the B-spline transform tx: metric, sampling,
    optimizer and pyramid as the settings say (records the sampling fractions in s)."""
    lv, sigmas = s["levels"], s["smoothing_sigmas"]
    reg = sitk.ImageRegistrationMethod()
    set_threads(reg, s["threads"])
    if s["metric"] == "mean_squares":
        reg.SetMetricAsMeanSquares()
    elif s["metric"] == "mattes":
        reg.SetMetricAsMattesMutualInformation(numberOfHistogramBins=int(s["mi_bins"]))
    else:
        raise InputError(f"B-spline metric must be 'mean_squares' or 'mattes', got "
                         f"{s['metric']!r}")
    # ITK shrinks every axis by the level's factor: the voxels at each level, and the fraction
    # of them to sample so that at most max_samples enter the metric
    size = np.asarray(fixed.GetSize())
    voxels = [int(np.prod(np.maximum(1, size // f))) for f in lv]
    fractions = [1.0 if s["max_samples"] is None else min(1.0, s["max_samples"] / n)
                 for n in voxels]
    s["sampling_fractions"] = tuple(fractions)
    if min(fractions) < 1:
        reg.SetMetricSamplingStrategy(reg.RANDOM)
        reg.SetMetricSamplingPercentagePerLevel(fractions, int(s["seed"]))
    else:
        reg.SetMetricSamplingStrategy(reg.NONE)
    reg.SetInterpolator(sitk.sitkLinear)
    if s["optimizer"] == "lbfgsb":
        reg.SetOptimizerAsLBFGSB(
            gradientConvergenceTolerance=float(s["gradient_tolerance"]),
            numberOfIterations=int(s["iterations"]),
            maximumNumberOfCorrections=int(s["max_corrections"]),
            maximumNumberOfFunctionEvaluations=int(s["max_function_evaluations"]),
            costFunctionConvergenceFactor=float(s["cost_convergence_factor"]))
    elif s["optimizer"] == "gradient_descent":
        # the learning rate is re-estimated at each iteration so that no point moves more than
        # the smallest voxel size in one step
        reg.SetOptimizerAsGradientDescent(
            learningRate=1.0, numberOfIterations=int(s["iterations"]),
            estimateLearningRate=reg.EachIteration,
            maximumStepSizeInPhysicalUnits=min(fixed.GetSpacing()))
        reg.SetOptimizerScalesFromPhysicalShift()
    else:
        raise InputError(f"B-spline optimizer must be 'lbfgsb' or 'gradient_descent', got "
                         f"{s['optimizer']!r}")
    reg.SetShrinkFactorsPerLevel(list(lv))
    reg.SetSmoothingSigmasPerLevel(list(sigmas))
    reg.SmoothingSigmasAreSpecifiedInPhysicalUnitsOff()
    reg.SetInitialTransform(tx, inPlace=True)
    return reg


def _bspline_levels(levels, values, starts):
    """The per-level record of a B-spline run from its iteration events (level, iteration,
    metric) and the start times of its levels."""
    out = []
    for level, factor in enumerate(levels):
        v = [(it, m) for lev, it, m in values if lev == level]
        # LBFGSB fires the event at every function evaluation, line-search ones included
        out.append({"factor": factor, "evaluations": len(v),
                    "iterations": max(it for it, _ in v) + 1 if v else 0,
                    "metric_first": v[0][1] if v else None,
                    "metric_last": v[-1][1] if v else None,
                    "seconds": starts[level + 1] - starts[level] if level + 1 < len(starts) else None})
    return out
