"""An optimizer's phase (taoreg.inverse.phase): its Gauss-Newton start and the step bound."""
import numpy as np
import pytest

from taoreg.inverse.optimizer import NONLINEAR_STEP_BOUND, Optimizer, OptimizerSettings
from taoreg.inverse.phase import Phase
from tests.inverse.test_gradient import two_organ_setup

pytestmark = pytest.mark.mpi


def test_the_step_bound_damps_the_gauss_newton_start_just_enough(comm):
    """-taoreg_step_bound: H0 + lam diag(H0) with the smallest lam (in factors of 4) whose step
    -H0^-1 g changes no entry by more than the bound; none with the linear model by default."""
    s = two_organ_setup(comm)
    p = s.problem
    assert Optimizer(p, log=lambda *a: None).step_bound == 0.0  # linear: no bound
    assert NONLINEAR_STEP_BOUND > 0
    opt = Optimizer(p, OptimizerSettings(step_bound=0.02), log=lambda *a: None)
    x = s.x0.copy()
    phase = Phase(opt, x, s.params.is_E, "E", 1, joint=False)
    H = p.gauss_newton(x, "E")
    g = x.duplicate()
    p.objective_gradient(x, g)
    ga = g.getArray(readonly=True)[:s.params.n_E_local].copy()
    ga = comm.bcast(ga if comm.rank == 0 else None, root=0)
    assert np.abs(np.linalg.solve(H, ga)).max() > 0.02  # the undamped step is longer than the bound
    at = phase._gradient_at(x)
    Hb = phase._bounded(at, H, 0.02)
    D = np.diag(np.diag(0.5 * (H + H.T)))
    lam = float(np.diag(Hb - 0.5 * (H + H.T))[0] / D[0, 0])
    assert lam > 0 and np.allclose(Hb, 0.5 * (H + H.T) + lam * D)
    assert np.abs(np.linalg.solve(Hb, ga)).max() <= 0.02
    smaller = lam / 4 if lam > 1e-3 else 0.0  # the value tried before lam
    assert np.abs(np.linalg.solve(0.5 * (H + H.T) + smaller * D, ga)).max() > 0.02  # no more damping than needed
    np.testing.assert_allclose(phase._bounded(at, H, 1e9), 0.5 * (H + H.T))  # a bound already met: H itself
    phase.destroy()
    opt.destroy()


def test_an_entry_at_its_bound_is_cut_from_the_gauss_newton_start():
    """BLMVM steps along -H0^-1 P(g) (P: the gradient with the entries held at a bound zeroed).
    Coupled in H0, such an entry is moved off its bound against its own gradient and the
    direction can climb (the line-search failures of boundary 1 and lunglike 1); cut, the
    direction is the free entries' own Newton step, which descends."""
    from taoreg.inverse.phase import _cut
    H = np.array([[1.0, 0.9], [0.9, 1.0]])
    g = np.array([1.0, 2.0])  # entry 1 sits at its lower bound, its gradient pushing it below
    active = np.array([False, True])
    Pg = np.where(active, 0.0, g)
    assert g @ -np.linalg.solve(H, Pg) > 0  # uncut: the direction climbs
    Hc = _cut(H, active)
    d = -np.linalg.solve(Hc, Pg)
    assert g @ d < 0 and d[1] == 0.0 and d[0] == pytest.approx(-1.0)
    np.testing.assert_array_equal(_cut(H, np.array([False, False])), H)


def test_an_E_phase_starts_from_a_gauss_newton_matrix_cut_at_the_bounds(comm):
    """An E phase (no gradient at its start) cuts the entries that sit at a bound from H0."""
    s = two_organ_setup(comm)
    opt = Optimizer(s.problem, log=lambda *a: None)
    x = s.x0.copy()
    if comm.rank == 0:
        x.getArray()[0] = s.params.E_min[s.params.est[0]] / s.params.E0[s.params.est[0]]
    phase = Phase(opt, x, s.params.is_E, "E", 1, joint=False)
    phase.solve(x)
    H = phase.H0.H
    assert H[0, 1] == 0.0 and H[1, 0] == 0.0 and H[0, 0] > 0 and H[1, 1] > 0
    phase.destroy()
    opt.destroy()
