"""Signed distance maps: accuracy at the surface, sign, gradient consistency, extrapolation."""
import numpy as np
import pytest
from skimage import measure

from taoreg.errors import InputError
from taoreg.inverse.distance import (
    DistanceMap,
    closest_points_on_triangles,
    distance_map,
)
from taoreg.inverse.surfaces import count_open_edges, make_surface


def ball_surface(radius=10.0, voxel=1.0):
    g = np.arange(-radius - 5, radius + 5 + voxel / 2, voxel)
    X, Y, Z = np.meshgrid(g, g, g, indexing="ij")
    v, f, _, _ = measure.marching_cubes(np.sqrt(X**2 + Y**2 + Z**2), radius, spacing=(voxel,) * 3)
    return v + g[0], f


@pytest.fixture(scope="module")
def ball():
    v, f = ball_surface()
    return v, f, distance_map(v, f, spacing=1.0, margin=6.0)


def test_closest_point_on_triangle_regions():
    a, b, c = np.array([[0.0, 0, 0]]), np.array([[1.0, 0, 0]]), np.array([[0.0, 1, 0]])
    cases = {(0.2, 0.2, 1.0): (0.2, 0.2, 0), (-1, -1, 0): (0, 0, 0), (2, -0.5, 0.3): (1, 0, 0),
             (0.5, -2, 0): (0.5, 0, 0), (1, 1, 0): (0.5, 0.5, 0), (-0.3, 0.5, 0): (0, 0.5, 0)}
    for p, q in cases.items():
        got = closest_points_on_triangles(np.array([p], dtype=float), a, b, c)[0]
        assert np.allclose(got, q), (p, got)


def test_exact_at_surface_and_sign(ball):
    v, f, dm = ball
    rng = np.random.default_rng(0)
    bary = rng.dirichlet([1, 1, 1], size=4000)
    on = np.einsum("ij,ijk->ik", bary, v[f[rng.integers(0, len(f), 4000)]])
    assert np.abs(dm(on, gradient=False)).max() < 0.05 * dm.spacing[0]  # a small fraction of h
    p = rng.uniform(-14, 14, size=(3000, 3))
    r = np.linalg.norm(p, axis=1)
    clear = np.abs(r - 10) > 0.3  # away from the faceted surface, the sign is the ball's
    assert np.all(np.sign(dm(p[clear], gradient=False)) == np.sign(r[clear] - 10))
    far = np.abs(r - 10) < 4
    assert np.allclose(dm(p[far], gradient=False), r[far] - 10, atol=0.1)


def test_gradient_consistent_with_values(ball):
    _, _, dm = ball
    rng = np.random.default_rng(1)
    p = rng.uniform(-20, 20, size=(200, 3))  # also outside the grid
    _, g = dm(p)
    e = 1e-6
    fd = np.stack([(dm(p + e * d, False) - dm(p - e * d, False)) / (2 * e) for d in np.eye(3)], axis=1)
    assert np.abs(fd - g).max() < 1e-6


def test_interpolant_is_scipys_cubic_spline():
    """Inside the grid the map is the cubic B-spline interpolant of its samples, as scipy's
    map_coordinates computes it (mirror boundary), on an anisotropic grid off the origin."""
    from scipy import ndimage

    rng = np.random.default_rng(3)
    values = rng.normal(size=(9, 7, 6))
    origin, spacing = np.array([-3.0, 2.0, 5.0]), np.array([1.0, 0.5, 2.0])
    dm = DistanceMap(origin, spacing, values)
    p = origin + rng.uniform(0, 1, size=(500, 3)) * (np.array(values.shape) - 1) * spacing
    t = ((p - origin) / spacing).T
    expected = ndimage.map_coordinates(values, t, order=3, mode="mirror")
    phi, g = dm(p)
    assert np.abs(phi - expected).max() < 1e-12
    assert np.abs(dm(p, gradient=False) - expected).max() < 1e-12
    e = 1e-5  # central differences of scipy's interpolant, per axis in mm
    fd = np.stack([(ndimage.map_coordinates(values, t + e * d[:, None], order=3, mode="mirror")
                    - ndimage.map_coordinates(values, t - e * d[:, None], order=3, mode="mirror")) / (2 * e * h)
                   for d, h in zip(np.eye(3), spacing)], axis=1)
    assert np.abs(fd - g).max() < 1e-7


def test_extrapolation_outside_grid_is_continuous_and_finite(ball):
    _, _, dm = ball
    edge = dm.upper - 1e-9
    inside, outside = dm(edge[None], False)[0], dm((dm.upper + 1e-9)[None], False)[0]
    assert abs(inside - outside) < 1e-6
    far = dm(np.array([[1e6, -1e6, 3e5]]), False)[0]
    assert np.isfinite(far) and far > 1e6
    assert np.isclose(dm(np.array([[40.0, 0, 0]]), False)[0], 30.0, atol=0.1)


def test_closest_point_vectors_land_on_surface(ball):
    _, _, dm = ball
    p = np.array([[13.0, 0, 0], [0, -7.0, 0], [2.0, 3.0, 12.0]])
    q = p + dm.closest_point_vectors(p)
    assert np.abs(np.linalg.norm(q, axis=1) - 10).max() < 0.1


def test_open_surface_refused():
    v, f = ball_surface()
    assert count_open_edges(f) == 0
    with pytest.raises(InputError, match="not closed"):
        make_surface(v, f[10:])
    bad = v.copy()
    bad[0, 0] = np.inf
    with pytest.raises(InputError, match="non-finite"):
        make_surface(bad, f)


def test_anisotropic_spacing():
    v, f = ball_surface(8.0)
    dm = distance_map(v, f, spacing=(1.0, 1.0, 2.0), margin=5.0)
    p = np.array([[0, 0, 4.0], [0, 0, 13.0], [9.0, 0, 0], [0, 5.0, -5.0]])
    assert np.allclose(dm(p, False), [-4, 5, 1, np.hypot(5, 5) - 8], atol=0.15)
    assert isinstance(dm, DistanceMap)
