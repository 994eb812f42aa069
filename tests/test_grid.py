"""Voxel grids in physical space: centres and bounds as ITK computes them, box overlap."""
import numpy as np

from taoreg.grid import overlap, physical_bounds, voxel_centres
from tests.helpers.grids import reference_image


def test_voxel_centres_and_bounds_follow_itk():
    ref = reference_image()
    n = int(np.prod(ref.GetSize()))
    y = voxel_centres(ref)
    nx, ny, _ = ref.GetSize()
    itk = [ref.TransformIndexToPhysicalPoint((f % nx, (f // nx) % ny, f // (nx * ny)))
           for f in range(n)]
    np.testing.assert_allclose(y, itk, atol=1e-12)
    np.testing.assert_array_equal(voxel_centres(ref, 100, 250), y[100:250])
    lo, hi = physical_bounds(ref)
    np.testing.assert_allclose(lo, y.min(axis=0), atol=1e-12)
    np.testing.assert_allclose(hi, y.max(axis=0), atol=1e-12)
    assert overlap(ref, (lo - 1, lo))  # touching at a corner
    assert overlap(ref, ref)
    assert overlap(ref, (np.array([-20.0] * 3), np.array([20.0] * 3)))
    assert not overlap(ref, (hi + 0.1, hi + 5))
