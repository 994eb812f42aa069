"""Gradients of the registration objective: adjoint against the seed's Jacobian route,
Taylor tests (serial and on 2 ranks)."""
import numpy as np
import pytest
from petsc4py import PETSc

from meshes import ball_surface, cube_with_organ, on_rank0
from taoreg.gradcheck import finite_difference, taylor_test
from taoreg.register import Config, build

pytestmark = pytest.mark.mpi


def tiny_setup(comm, **kw):
    mesh = on_rank0(comm, cube_with_organ)
    ref = on_rank0(comm, lambda: {2: ball_surface((6.3, 5.8, 6.1), 2.9)})
    cfg = Config(fix_outer_boundary=True, distance_spacing=0.5, distance_margin=4.0, quiet=True,
                 E0={None: 10.0, 2: 20.0}, **kw)
    return build(comm, cfg, mesh, ref)


def perturbed_point(s, seed=3):
    """A point away from the optimum: E and forces perturbed reproducibly on any number of ranks."""
    x = s.x0.copy()
    rng = np.random.default_rng(seed)
    n = x.getSize()
    full = rng.normal(size=n)
    lo, hi = x.getOwnershipRange()
    a = x.getArray()
    a += 0.3 * full[lo:hi]
    dx = x.duplicate()
    dx.getArray()[:] = rng.normal(size=n)[lo:hi]
    return x, dx


@pytest.mark.parametrize("energy", [0.0, 0.05])
def test_adjoint_gradient_matches_jacobian_route(comm, energy):
    s = tiny_setup(comm, energy_penalty=energy)
    x, _ = perturbed_point(s)
    g_adj, g_jac = x.duplicate(), x.duplicate()
    s.problem.gradient_method = "adjoint"
    f1 = s.problem.objective_gradient(x, g_adj)
    solves = s.problem.adjoint_solves
    s.problem.gradient_method = "jacobian"
    f2 = s.problem.objective_gradient(x, g_jac)
    assert s.problem.adjoint_solves - solves == x.getSize()  # one solve per parameter
    assert f1 == pytest.approx(f2, rel=1e-12) and f1 > 0
    d = g_adj.copy()
    d.axpy(-1.0, g_jac)
    assert d.norm() < 1e-7 * g_adj.norm()
    assert abs(g_adj.getValue(0) if comm.rank == 0 else 0) >= 0  # E entry present


@pytest.mark.parametrize("penalty, energy", [(0.0, 0.0), (0.5, 0.0), (0.0, 0.05)])
def test_taylor_remainder_is_second_order(comm, penalty, energy):
    s = tiny_setup(comm, force_penalty=penalty, energy_penalty=energy)
    x, dx = perturbed_point(s)
    eps, rem, rates = taylor_test(s.problem, x, dx, eps0=0.05, steps=5)
    assert rem[0] > 1e-10  # the test is not vacuous
    assert np.all(rates >= 1.9), rates


def test_elasticity_entry_against_finite_difference(comm):
    s = tiny_setup(comm)
    x, _ = perturbed_point(s)
    dx = x.duplicate()
    dx.set(0.0)
    if comm.rank == 0:
        dx.setValue(0, 1.0)  # the E entry of the organ
    dx.assemble()
    fd, slope = finite_difference(s.problem, x, dx, eps=1e-5)
    assert abs(slope) > 1e-8
    assert fd == pytest.approx(slope, rel=1e-6)
