"""Intensity-based registrations to compare taoreg with, as in Lee et al.'s Table 1.

Each method returns (field, seconds): a displacement field on the reference (fixed) grid,
sitkVectorFloat64 pixels, in ITK's convention (the reference point y maps to the moving point
y + D(y), physical mm), and the wall-clock time it took.  taoreg.imaging.metrics scores such fields.

- identity: the zero field, i.e. the "rigid" row: the bones are already aligned, nothing else
  is done.
- demons: SimpleITK's diffeomorphic (or fast symmetric forces) Demons on an explicit pyramid.
  With replace_label, the voxels of that label (the prostate) are set to the label's mean
  intensity in both images first, so that Demons cannot follow the landmarks' contrast inside
  the organ and must move the organ as a whole, from its boundary, as the physical method does.
- bspline: a cubic B-spline free-form deformation optimized by sitk.ImageRegistrationMethod.

Default settings are in DEFAULTS; pass report={} to get the settings actually used and what
happened at each level (iterations, metric values, stop condition, time).

Reproducibility: both methods are deterministic.  Nothing is random except the B-spline
metric's sampling of large images, whose seed is fixed (DEFAULTS["bspline"]["seed"]).  The
Demons updates are per voxel, and SimpleITK 2.5 combined the B-spline metric's per-thread
partial sums reproducibly: the fields came out bit-for-bit identical with 1, 2, 3 and 8 threads,
with and without sampling (tests/compare/test_baselines.py checks 1 against 3).  The number of
threads is therefore left to SimpleITK's global default (threads=None, all cores); threads=1
is the fallback should another ITK build reduce in a thread-dependent order.  It is set per
filter, never globally: other code in the process may rely on the global default.
"""
import copy
import time

import numpy as np
import SimpleITK as sitk

from ..errors import InputError
from ..imaging.grid import check_image, check_same_grid

__all__ = ["identity", "demons", "bspline", "replace_label_by_mean", "prepare_images", "DEFAULTS",
           "settings"]

DEFAULTS = {
    "identity": {},
    "demons": {
        # diffeomorphic: the update is exponentiated, so the map stays invertible (no folding),
        # as a physical model's map does at these deformations
        "variant": "diffeomorphic",
        # nominal shrink factors, coarse to fine; a 30 mm prostate is ~8 voxels wide at /4
        "levels": (4, 2, 1),
        # coarse levels are cheap and do the large motions; the fine level only refines
        "iterations": (100, 50, 25),
        # Gaussian sd of the field smoothing (the Demons regularizer) in mm at the finest level,
        # scaled with the level so that it is the same number of voxels at each level: the
        # best of the tuning sweep (taoreg.compare.tune, 1 to 4.5 mm; the README has its table)
        "smoothing_sigma": 1.0,
        # stop a level when the field's RMS change per iteration is below this (mm): ITK's default
        "max_rms_error": 0.02,
        # ITK's default cap of an update step (about half a voxel: ITK scales it with the mean
        # spacing): keeps each step within the linear range of the image gradient
        "max_step_length": 0.5,
        # histogram matching of the moving image to the reference (Demons assumes equal
        # intensities): the settings of ITK's Demons example; thresholding at the mean leaves
        # out the air/background
        "histogram_match": True,
        "histogram_levels": 1024,
        "match_points": 7,
        "threads": None,
    },
    "bspline": {
        # control-point spacing (mm): coarse enough to be regularized by the spline's smoothness
        # alone (no bending energy term in sitk); 20 mm was the better of the sweep's 20 and 30
        # mm (the README has the table; finer grids did not finish in its time)
        "mesh_size_mm": 20.0,
        "levels": (4, 2, 1),
        # image smoothing sd per level in voxels (half the shrink factor, the anti-aliasing of
        # ITK's pyramid); none at full resolution
        "smoothing_sigmas": None,
        # mean squares after histogram matching: the same criterion Demons minimizes, for
        # intra-patient CT of one modality, so the two baselines differ only in their
        # transformation model; "mattes" (Mattes mutual information) is there for images whose
        # intensities do not correspond (contrast agent, other scanner)
        "metric": "mean_squares",
        "histogram_match": True,
        "histogram_levels": 1024,
        "match_points": 7,
        "mi_bins": 50,
        # at most this many voxels enter the metric per level, drawn at random with a fixed
        # seed (all voxels if fewer): 2e5 samples determine a few thousand coefficients well,
        # and bound the cost per evaluation (~3 us per voxel) on a 512x512x100 CT; None: all
        "max_samples": 200000,
        "seed": 20100414,
        # L-BFGS-B: quasi-Newton, needs no step size nor parameter scales (the B-spline
        # coefficients are all in mm); iterations per level
        "optimizer": "lbfgsb",
        "iterations": 100,
        "gradient_tolerance": 1e-5,
        "max_corrections": 5,
        "max_function_evaluations": 1000,
        "cost_convergence_factor": 1e7,
        "threads": None,
    },
}


def settings(method, **overrides):
    """The settings of a method: its DEFAULTS updated by the given keyword arguments."""
    if method not in DEFAULTS:
        raise InputError(f"unknown baseline {method!r}; known: {', '.join(DEFAULTS)}")
    s = copy.deepcopy(DEFAULTS[method])
    unknown = set(overrides) - set(s)
    if unknown:
        raise InputError(f"unknown setting(s) for {method}: {', '.join(sorted(unknown))}; "
                         f"known: {', '.join(s)}")
    s.update(overrides)
    return s


# --- helpers ------------------------------------------------------------------------------

def _check_levels(levels, iterations=None):
    levels = tuple(int(f) for f in levels)
    if not levels or min(levels) < 1:
        raise InputError(f"levels must be shrink factors >= 1, got {levels}")
    if iterations is not None:
        its = np.atleast_1d(iterations)
        if its.size not in (1, len(levels)):
            raise InputError(f"iterations needs one value, or one per level ({len(levels)}), "
                             f"got {tuple(its)}")
        iterations = tuple(int(n) for n in np.broadcast_to(its, (len(levels),)))
        if min(iterations) < 0:
            raise InputError(f"iterations must be >= 0, got {iterations}")
    return levels, iterations


def _zero_field(reference):
    field = sitk.Image(reference.GetSize(), sitk.sitkVectorFloat64, 3)
    field.CopyInformation(reference)
    return field


def _threads(obj, n):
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


def _level_factors(image, factor):
    """Per-axis shrink factors for a nominal factor: along a coarse axis (spacing larger than
    the finest) proportionally less, so that coarse voxels are about isotropic (a 1x1x3 mm grid
    shrinks by (4, 4, 1) at level 4), and never below 4 voxels along an axis."""
    spacing = np.asarray(image.GetSpacing())
    size = np.asarray(image.GetSize())
    f = np.maximum(1, np.round(factor * spacing.min() / spacing)).astype(int)
    return np.minimum(f, np.maximum(1, size // 4))


def _pyramid_image(image, factors):
    """Smooth (Gaussian sd of half a shrink factor, in voxels, the anti-aliasing of ITK's
    pyramids) and subsample; ShrinkImageFilter keeps the physical extent centred."""
    if (factors == 1).all():
        return image
    variance = [(0.5 * f * sp) ** 2 if f > 1 else 0.0
                for f, sp in zip(factors, image.GetSpacing())]
    smooth = sitk.DiscreteGaussian(image, variance=variance, maximumKernelWidth=64,
                                   useImageSpacing=True)
    return sitk.Shrink(smooth, [int(f) for f in factors])


def _resample_field(field, grid, threads):
    """A displacement field linearly interpolated onto another grid; points past the field's
    buffer take the nearest value (not zero, which would tear the border)."""
    if (field.GetSize() == grid.GetSize() and np.allclose(field.GetSpacing(), grid.GetSpacing())
            and np.allclose(field.GetOrigin(), grid.GetOrigin())
            and np.allclose(field.GetDirection(), grid.GetDirection())):
        return field
    r = _threads(sitk.ResampleImageFilter(), threads)
    r.SetReferenceImage(grid)
    r.SetInterpolator(sitk.sitkLinear)
    r.SetOutputPixelType(sitk.sitkVectorFloat64)
    r.SetUseNearestNeighborExtrapolator(True)
    return r.Execute(field)


# --- methods ------------------------------------------------------------------------------

def identity(reference):
    """The zero displacement field on the reference grid: the "rigid" baseline (bones already
    aligned by the preprocessing, soft tissue left where it is)."""
    t0 = time.perf_counter()
    check_image(reference, "reference", scalar=True)
    return _zero_field(reference), time.perf_counter() - t0


def demons(reference_image, moving_image, moving_labels=None, replace_label=None,
           reference_labels=None, levels=None, iterations=None, smoothing_sigma=None,
           report=None, **options):
    """Multi-resolution Demons from the moving to the reference image.

    The moving image is resampled onto the reference grid (after the optional label
    replacement and histogram matching), both are smoothed and shrunk per level (see
    _level_factors: about isotropic coarse voxels), and the field of each level, linearly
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
    field = sitk.Cast(_resample_field(field, fixed, s["threads"]), sitk.sitkVectorFloat64)
    field.CopyInformation(reference_image)  # exactly the reference's header, not a rounded one
    seconds = time.perf_counter() - t0
    if report is not None:
        report.update(method="demons", settings=s, levels=levels_report, seconds=seconds)
    return field, seconds


def _demons_settings(given, options, replace_label):
    """The settings of a Demons run, checked (see DEFAULTS["demons"])."""
    s = settings("demons", **given, **options)
    s["levels"], s["iterations"] = _check_levels(s["levels"], s["iterations"])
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
    f = _level_factors(fixed, factor)
    fixed_l, moving_l = _pyramid_image(fixed, f), _pyramid_image(moving, f)
    init = _zero_field(fixed_l) if field is None else _resample_field(field, fixed_l, s["threads"])
    if s["variant"] == "diffeomorphic":
        flt = sitk.DiffeomorphicDemonsRegistrationFilter()
        # symmetric (ESM) forces: the average of fixed and warped-moving gradients, which
        # converges faster and more evenly than either alone
        flt.SetUseGradientType(flt.Symmetric)
    else:
        flt = sitk.FastSymmetricForcesDemonsRegistrationFilter()
    _threads(flt, s["threads"])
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
    lv, _ = _check_levels(s["levels"])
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
    _threads(reg, s["threads"])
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
