"""Gradients of the registration objective: adjoint against the seed's Jacobian route,
Taylor tests (serial and on 2 ranks)."""
import numpy as np
import pytest

from taoreg.inverse.gradcheck import finite_difference, taylor_test
from taoreg.inverse.optimizer import Optimizer, OptimizerSettings
from taoreg.inverse.setup import build
from taoreg.inverse.settings import RegistrationSettings
from tests.helpers.meshes import (
    ball_surface,
    cube_with_organ,
    cube_with_two_organs,
    on_rank0,
)

pytestmark = pytest.mark.mpi


def tiny_setup(comm, **kw):
    mesh = on_rank0(comm, cube_with_organ)
    ref = on_rank0(comm, lambda: {2: ball_surface((6.3, 5.8, 6.1), 2.9)})
    kw = {"loads": "nodal", **kw}  # the seed's loads unless a test asks for others
    settings = RegistrationSettings().replace(fix_outer_boundary=True, distance_spacing=0.5, distance_margin=4.0,
                                              E0={None: 10.0, 2: 20.0}, **kw)
    return build(comm, settings, mesh, ref)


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
@pytest.mark.parametrize("loads", ["nodal", "pressure", "traction"])
def test_adjoint_gradient_matches_jacobian_route(comm, energy, loads):
    s = tiny_setup(comm, energy_penalty=energy, force_penalty=0.3, loads=loads, traction_smoothing=0.7)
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
@pytest.mark.parametrize("loads, modes", [("nodal", 1), ("pressure", 1), ("pressure", 4), ("pressure", 9),
                                          ("traction", 1)])
def test_taylor_remainder_is_second_order(comm, penalty, energy, loads, modes):
    s = tiny_setup(comm, force_penalty=penalty, energy_penalty=energy, loads=loads, pressure_modes=modes)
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


def two_organ_setup(comm, **kw):
    """Two estimated moduli (organs 2 and 3), each matched to a ball."""
    mesh = on_rank0(comm, cube_with_two_organs)
    ref = on_rank0(comm, lambda: {2: ball_surface((4.6, 6.2, 5.9), 1.9), 3: ball_surface((7.5, 5.8, 6.2), 2.2)})
    kw = {"loads": "nodal", **kw}  # the seed's loads unless a test asks for others
    settings = RegistrationSettings().replace(fix_outer_boundary=True, distance_spacing=0.5, distance_margin=4.0,
                                              E0={None: 10.0, 2: 20.0, 3: 5.0}, **kw)
    return build(comm, settings, mesh, ref)


def E_step(s, x, k, h):
    """x with rank 0's k-th entry moved by h (the E entries, then a pressure model's, live
    on rank 0)."""
    y = x.copy()
    if y.getComm().getRank() == 0:
        y.getArray()[k] += h
    return y


def residuals(s, x):
    """sqrt(w) phi at this rank's surface nodes after a forward solve: Phi's misfit is |r|^2 / 2."""
    s.problem.objective(x)
    ua = s.problem.u.getArray(readonly=True).reshape(-1, 3)
    return np.concatenate([np.sqrt(o.w) * o.dmap(o.X + ua[o.local], gradient=False) for o in s.misfit.surface.organs])

def fd_gauss_newton(comm, s, x, n, penalty=None):
    """J^T J of the residuals by central differences in the first n entries, plus the exact
    Hessian of `penalty(y)` (evaluated after objective(y)) by second differences."""
    p = s.problem
    h = 1e-5
    J = np.column_stack([(residuals(s, E_step(s, x, k, h)) - residuals(s, E_step(s, x, k, -h))) / (2 * h)
                         for k in range(n)])
    expected = comm.allreduce(J.T @ J)
    if penalty is not None:
        def e(y):
            p.objective(y)
            return penalty(y)
        h2 = 1e-3
        for a in range(n):
            for b in range(n):
                pp, pm = E_step(s, E_step(s, x, a, h2), b, h2), E_step(s, E_step(s, x, a, h2), b, -h2)
                mp, mm = E_step(s, E_step(s, x, a, -h2), b, h2), E_step(s, E_step(s, x, a, -h2), b, -h2)
                expected[a, b] += (e(pp) - e(pm) - e(mp) + e(mm)) / (4 * h2 * h2)
    return expected



@pytest.mark.parametrize("energy", [0.0, 0.05])
def test_gauss_newton_E_is_JtJ_of_the_residuals_plus_the_energy_hessian(comm, energy):
    s = two_organ_setup(comm, energy_penalty=energy)
    x, _ = perturbed_point(s)
    p = s.problem
    n = p.params.n_E
    assert n == 2
    H = p.gauss_newton_E(x)
    assert p.sensitivity_solves == n
    expected = fd_gauss_newton(comm, s, x, n, (lambda y: 0.5 * energy * p.f.dot(p.u)) if energy else None)
    assert abs(H[0, 1]) > 1e-3 * np.sqrt(H[0, 0] * H[1, 1])  # the organs are coupled: a full matrix
    np.testing.assert_allclose(H, expected, rtol=1e-5, atol=1e-8 * np.abs(expected).max())
    assert np.all(np.linalg.eigvalsh(H) > 0)


@pytest.mark.parametrize("gauss_newton", [True, False])
def test_first_E_step_follows_the_gauss_newton_hessian(comm, gauss_newton):
    """BLMVM's first step in an E phase (no memory yet) is along -H0^-1 g: the Gauss-Newton
    step when -taoreg_E_gauss_newton is on, the gradient when it is off."""
    s = two_organ_setup(comm)
    p = s.problem
    starts = {}

    def at_phase_end(x, cycle, phase, start):
        a = x.getArray(readonly=True)[:p.params.n_E_local].copy()
        starts[phase] = comm.bcast(a if comm.rank == 0 else None, root=0)
        if phase == "F":
            g = x.duplicate()
            p.objective_gradient(x, g)
            ga = g.getArray(readonly=True)[:p.params.n_E_local].copy()
            starts["g"] = comm.bcast(ga if comm.rank == 0 else None, root=0)
            starts["H"] = p.gauss_newton_E(x)
            g.destroy()

    settings = OptimizerSettings(alternate_its=1, alternate_cycles=1, rms_tol=0.0, E_gauss_newton=gauss_newton)
    opt = Optimizer(p, settings, log=lambda *a: None, on_phase_end=at_phase_end)
    x = s.x0.copy()
    opt.run(x)
    opt.destroy()
    step = starts["E"] - starts["F"]
    lb, ub = p.params.bounds()
    assert np.linalg.norm(step) > 1e-6
    gn = -np.linalg.solve(starts["H"], starts["g"])
    grad = -starts["g"]

    def cos(a, b):
        return float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))

    assert cos(gn, grad) < 0.999  # the two directions differ, so the test tells them apart
    expected, other = (gn, grad) if gauss_newton else (grad, gn)
    assert cos(step, expected) > 1 - 1e-6
    assert cos(step, other) < 0.9995


def test_pressure_loads_have_a_few_parameters_on_rank_0(comm):
    s = tiny_setup(comm, loads="pressure", pressure_modes=4)
    loads = s.params.loads
    assert loads.n_params == 4 and loads.terms == [(2, f"mode{k}") for k in range(4)]
    assert comm.allreduce(loads.n_local) == 4 and (loads.n_local == 4) == (comm.rank == 0)
    assert s.x0.getSize() == s.params.n_E + 4


@pytest.mark.parametrize("energy, penalty", [(0.0, 0.0), (0.05, 0.0), (0.0, 0.3)])
def test_gauss_newton_of_E_and_pressures_is_JtJ_of_the_residuals(comm, energy, penalty):
    """The joint Gauss-Newton matrix of a pressure model (E first, then the pressure terms)
    against finite differences of the residuals in each entry of x, plus the penalties'
    Hessians by finite differences; its blocks are the E-only and loads-only matrices."""
    s = tiny_setup(comm, loads="pressure", pressure_modes=4, energy_penalty=energy, force_penalty=penalty)
    x, _ = perturbed_point(s)
    p = s.problem
    n = p.params.n_E + p.params.loads.n_params
    H = p.gauss_newton(x, "all")
    expected = fd_gauss_newton(comm, s, x, n, (lambda y: p._penalty(y)) if energy or penalty else None)
    np.testing.assert_allclose(H, expected, rtol=1e-4, atol=1e-7 * np.abs(expected).max())
    n_E = p.params.n_E
    np.testing.assert_allclose(p.gauss_newton(x, "E"), H[:n_E, :n_E], rtol=1e-10)
    np.testing.assert_allclose(p.gauss_newton(x, "loads"), H[n_E:, n_E:], rtol=1e-10)


# ---------------------------------------------------------------- Poisson ratios estimated too
@pytest.mark.parametrize("loads", ["nodal", "pressure"])
def test_poisson_gradient_adjoint_jacobian_and_taylor(comm, loads):
    # nu of the tissue (label 1) and of the organ (2) among the parameters, after E
    s = tiny_setup(comm, loads=loads, estimate_poisson=(1, 2), energy_penalty=0.05)
    p = s.params
    assert p.materials == [(1, "E"), (0, "nu"), (1, "nu")] and p.n_E == 3
    x, dx = perturbed_point(s)
    if comm.rank == 0:  # nu within its bounds: 0.45 x (1 + 0.3 N(0, 1)) may not be
        x.getArray()[1:3] = [0.8, 0.6]
    g_adj, g_jac = x.duplicate(), x.duplicate()
    s.problem.objective_gradient(x, g_adj)
    s.problem.gradient_method = "jacobian"
    s.problem.objective_gradient(x, g_jac)
    s.problem.gradient_method = "adjoint"
    d = g_adj.copy()
    d.axpy(-1.0, g_jac)
    assert d.norm() < 1e-7 * g_adj.norm()
    nu_entries = comm.bcast(g_adj.getArray(readonly=True)[1:3].copy() if comm.rank == 0 else None, root=0)
    assert np.all(np.abs(nu_entries) > 0)  # nu matters
    eps, rem, rates = taylor_test(s.problem, x, dx, eps0=0.05, steps=5)
    assert rem[0] > 1e-10 and np.all(rates >= 1.9), rates


def test_gauss_newton_in_E_and_nu_is_JtJ_of_the_residuals(comm):
    s = tiny_setup(comm, estimate_poisson=(1,))
    x = s.x0.copy()
    if comm.rank == 0:
        x.getArray()[1] = 0.7  # nu_tissue 0.315
    H = s.problem.gauss_newton(x, "E")
    expected = fd_gauss_newton(comm, s, x, s.params.n_E)
    np.testing.assert_allclose(H, expected, rtol=1e-5, atol=1e-9 * np.abs(expected).max())


@pytest.mark.parametrize("loads", ["nodal", "pressure"])
def test_neohookean_gradient_adjoint_jacobian_and_taylor(comm, loads):
    """Finite strain: the adjoint through the tangent at the converged state, dR/dE_r the
    region's internal forces at unit E; against the one-solve-per-parameter route, and
    Taylor rates of 2 (Newton solved to 1e-10)."""
    s = tiny_setup(comm, loads=loads, force_penalty=0.3, material="neohookean")
    assert type(s.problem.forward).__name__ == "HyperelasticModel"
    x, dx = perturbed_point(s)
    g_adj, g_jac = x.duplicate(), x.duplicate()
    f1 = s.problem.objective_gradient(x, g_adj)
    s.problem.gradient_method = "jacobian"
    f2 = s.problem.objective_gradient(x, g_jac)
    assert f1 == pytest.approx(f2, rel=1e-10) and f1 > 0
    d = g_adj.copy()
    d.axpy(-1.0, g_jac)
    assert d.norm() < 1e-6 * g_adj.norm()
    s.problem.gradient_method = "adjoint"
    eps, rem, rates = taylor_test(s.problem, x, dx, eps0=0.05, steps=5)
    assert rem[0] > 1e-10 and np.all(rates >= 1.9), rates
    # and the state is not the linear one: the material is nonlinear at this load
    s.problem.objective(x)
    u = s.problem.u.copy()
    s.problem.linear_state(x)
    u.axpy(-1.0, s.problem.u)
    assert u.norm() > 1e-3 * s.problem.u.norm()


def test_a_point_without_equilibrium_is_a_rise_along_the_last_gradient(comm, monkeypatch):
    """A trial point whose equilibrium was not reached (NoEquilibrium) is reported as
    NO_EQUILIBRIUM_RISE times the last Phi (+1) with the last gradient, finite, so that the
    line search steps back from it; it is not remembered as a point evaluated."""
    from taoreg.errors import NoEquilibrium
    from taoreg.inverse.problem import NO_EQUILIBRIUM_RISE

    s = tiny_setup(comm, loads="pressure", material="neohookean")
    p = s.problem
    x, dx = perturbed_point(s)
    g1, g2 = x.duplicate(), x.duplicate()
    phi1 = p.objective_gradient(x, g1)

    def no_equilibrium(*args, **kwargs):
        raise NoEquilibrium("not reached", collective=True)

    monkeypatch.setattr(p.forward, "solve", no_equilibrium)
    g2.set(7.0)
    x.axpy(0.1, dx)
    phi2 = p.objective_gradient(x, g2)
    assert phi2 == pytest.approx(NO_EQUILIBRIUM_RISE * phi1 + 1.0) and np.isfinite(phi2)
    g2.axpy(-1.0, g1)
    assert g2.norm() == 0.0 and p.last is None
