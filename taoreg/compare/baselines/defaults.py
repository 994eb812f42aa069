"""The baselines' default settings, each with its reason, and the settings of one run: the
defaults updated by the caller's keyword arguments, unknown names refused."""
import copy

import numpy as np

from ...errors import InputError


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


def check_levels(levels, iterations=None):
    """(levels, iterations) checked: shrink factors >= 1, and iterations (None, one value, or one
    per level) as one count >= 0 per level."""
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

