"""The data terms beyond the surfaces: the image term (ssd, lncc) and the landmark pairs.

Their derivatives go through the same adjoint solve as the surface term's; the Taylor tests
run on 1 and 2 ranks.  The test images are multilinear in x, y, z, which trilinear
interpolation reproduces exactly: the interpolant is then smooth across the voxel faces and
the Taylor remainder is second order to round-off (with a textured image it is second order
only on average, as points cross voxel faces).
"""
import numpy as np
import pytest

from taoreg.errors import InputError
from taoreg.inverse.dataterms import ImageData
from taoreg.inverse.gradcheck import taylor_test
from taoreg.inverse.image import Volume
from taoreg.inverse.setup import build
from taoreg.inverse.settings import RegistrationSettings
from tests.helpers.meshes import ball_surface, cube_with_organ, on_rank0

pytestmark = pytest.mark.mpi

SHIFT = np.array([0.3, -0.2, 0.1])  # mm: the reference is the moving image moved by this


def multilinear(p):
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    return 3.0 * x - 2.0 * y * z + 0.4 * x * y * z + z * x


def volume(shift=0.0, h=0.7, n=20, origin=-0.5):
    ijk = np.stack(np.meshgrid(*[np.arange(n)] * 3, indexing="ij"), axis=-1)
    o = np.full(3, origin)
    return Volume(multilinear(o + h * ijk - shift), o, h * np.eye(3))


def terms_setup(comm, images=True, pairs=None, **kw):
    mesh = on_rank0(comm, cube_with_organ)
    ref = on_rank0(comm, lambda: {2: ball_surface((6.3, 5.8, 6.1), 2.9)})
    settings = RegistrationSettings().replace(fix_outer_boundary=True, distance_spacing=0.5, distance_margin=4.0,
                                              E0={None: 10.0, 2: 20.0}, loads="pressure", **kw)
    data = ImageData(volume(), volume(SHIFT)) if images and comm.rank == 0 else None
    return build(comm, settings, mesh, ref, data, pairs if comm.rank == 0 else None, log=lambda *a: None)


def perturbed(s, seed=3):
    x = s.x0.copy()
    rng = np.random.default_rng(seed)
    lo, hi = x.getOwnershipRange()
    x.getArray()[:] += 0.3 * rng.normal(size=x.getSize())[lo:hi]
    dx = x.duplicate()
    dx.getArray()[:] = rng.normal(size=x.getSize())[lo:hi]
    return x, dx


def translation(s, t):
    u = s.model.vec()
    u.getArray()[:] = np.tile(t, s.model.lm.n_owned)
    return u


PAIRS = (np.array([[6.0, 6.0, 6.0], [4.0, 5.0, 7.0], [8.0, 3.0, 9.0]]),
         np.array([[6.3, 6.0, 5.8], [4.0, 5.2, 7.0], [8.1, 3.0, 9.2]]))


def test_trilinear_sample_and_its_derivative():
    v = volume()
    rng = np.random.default_rng(0)
    p = rng.uniform(0.5, 12.0, size=(200, 3))
    f, g = v.sample(p)
    assert np.allclose(f, multilinear(p), atol=1e-9)  # exact on a multilinear function
    h = 1e-6
    fd = np.stack([(v.sample(p + h * e, gradient=False) - v.sample(p - h * e, gradient=False)) / (2 * h)
                   for e in np.eye(3)], axis=1)
    assert np.allclose(g, fd, atol=1e-5)
    # beyond the grid: the nearest face's value, no derivative across it
    out = np.array([[-3.0, 4.0, 4.0]])
    f_out, g_out = v.sample(out)
    assert f_out[0] == pytest.approx(v.sample(np.array([[-0.5, 4.0, 4.0]]), gradient=False)[0])
    assert g_out[0, 0] == 0.0 and g_out[0, 1] != 0.0
    # the voxels that may lie in a box: every voxel whose centre is in it, and few others
    rot = Volume(v.values, v.origin, np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]) @ v.A)
    lo, hi = np.array([-9.0, 2.0, 3.0]), np.array([-3.0, 7.0, 5.0])
    flat = rot.flat_in_box(lo, hi)
    c = rot.centres(np.arange(rot.values.size))
    inside = np.flatnonzero(np.all((c >= lo) & (c <= hi), axis=1))
    assert set(inside) <= set(flat) and len(flat) <= 3 * len(inside)


@pytest.mark.parametrize("metric", ["ssd", "lncc"])
def test_image_term_vanishes_at_the_true_translation(comm, metric):
    s = terms_setup(comm, image_metric=metric, image_weight=100.0, image_window=1.5)
    term = s.misfit.terms[0]
    u0, u1 = s.model.vec(), translation(s, SHIFT)
    at_rest = term(u0)
    g = s.model.vec()
    at_truth = term(u1, grad=g)
    assert at_rest > 1e-3 * 100.0  # the shift is seen
    # R(x + SHIFT) = M(x) exactly: the minimum along the line of translations is there
    # (lncc's eps keeps cc below 1 in the windows of little variance, so not 0)
    for f in (0.8, 1.2):
        assert term(translation(s, f * SHIFT)) > at_truth
    if metric == "ssd":
        assert at_truth < 1e-12 and g.norm() < 1e-10


def test_excluded_regions_leave_out_their_voxels(comm):
    every = terms_setup(comm, image_exclude=()).misfit.terms[0].N
    organs = terms_setup(comm).misfit.terms[0].N  # the default: the organ (label 2) left out
    assert 0 < organs < every
    with pytest.raises(InputError, match="image_exclude"):
        terms_setup(comm, image_exclude=(1, 2))


@pytest.mark.parametrize("metric", ["ssd", "lncc"])
def test_taylor_remainder_with_the_image_term(comm, metric):
    s = terms_setup(comm, image_metric=metric, image_weight=5000.0, image_window=1.5)
    x, dx = perturbed(s)
    s.problem.objective(x)
    assert s.misfit.values["image"] > s.misfit.values["surface"]  # the term the test is about dominates
    _, rem, rates = taylor_test(s.problem, x, dx, eps0=0.05, steps=5)
    assert rem[0] > 1e-8
    assert np.all(rates >= 1.9), rates


def test_landmark_pairs_value_gradient_and_gauss_newton(comm):
    s = terms_setup(comm, images=False, pairs=PAIRS, pair_weight=7.0)
    term = s.misfit.terms[0]
    t = np.array([0.1, 0.2, -0.3])
    value = term(translation(s, t))
    expected = 0.5 * 7.0 * np.sum((PAIRS[0] + t - PAIRS[1]) ** 2)
    assert value == pytest.approx(expected, rel=1e-12)
    assert term.count == 3
    # quadratic in u: its Gauss-Newton matrix is its Hessian, w sum_i a_i . b_i
    a, b = translation(s, np.array([1.0, 0, 0])), translation(s, np.array([0, 1.0, 1.0]))
    G = term.gauss_newton(s.model.vec(), [a, b])
    assert np.allclose(G, 7.0 * 3 * np.array([[1.0, 0.0], [0.0, 2.0]]))
    x, dx = perturbed(s)
    _, rem, rates = taylor_test(s.problem, x, dx, eps0=0.05, steps=5)
    assert rem[0] > 1e-8 and np.all(rates >= 1.9), rates


def test_a_pair_outside_the_mesh_is_named(comm):
    bad = (np.vstack([PAIRS[0], [[50.0, 0.0, 0.0]]]), np.vstack([PAIRS[1], [[50.0, 0.0, 0.0]]]))
    with pytest.raises(InputError, match="landmark pair 4 .* outside the moving mesh"):
        terms_setup(comm, images=False, pairs=bad)
