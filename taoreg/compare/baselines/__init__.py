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
from .bspline_registration import bspline
from .defaults import DEFAULTS, settings
from .demons_registration import demons
from .images import identity, prepare_images, replace_label_by_mean

__all__ = ["identity", "demons", "bspline", "replace_label_by_mean", "prepare_images", "DEFAULTS",
           "settings"]
