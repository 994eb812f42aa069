"""The optimizer's stopping rules (taoreg.inverse.optimizer)."""
import pytest

from taoreg.inverse.optimizer import Optimizer, OptimizerSettings
from tests.inverse.test_gradient import tiny_setup

pytestmark = pytest.mark.mpi


def test_a_cycle_that_makes_phi_worse_is_no_convergence_and_keeps_the_best(comm):
    s = tiny_setup(comm)
    opt = Optimizer(s.problem, OptimizerSettings(alternate_its=2, alternate_cycles=4, rms_tol=0.0),
                    log=lambda *a: None)
    real = opt._phase
    ends = {}

    def phase(x, iset, name, cycle, max_it, joint=False):
        reason = real(x, iset, name, cycle, max_it, joint)
        if cycle == 2 and name == "E":  # as a damaged state would: the loads 5x what they were
            x.getArray()[s.params.n_E_local:] *= 5.0
        ends[cycle] = s.problem.state_at(x)[0]
        return reason

    opt._phase = phase
    x = s.x0.copy()
    stop = opt.run(x)
    assert ends[2] > ends[1]  # the injected cycle did make Phi worse
    assert not opt.converged and "cycle 2 made the objective worse" in stop
    assert s.problem.objective(x) == pytest.approx(s.problem.best[0]) and s.problem.best[0] <= ends[1]
    opt.destroy()



def test_the_step_bound_damps_the_gauss_newton_start_just_enough(comm):
    """-taoreg_step_bound: H0 + lam diag(H0) with the smallest lam (in factors of 4) whose step
    -H0^-1 g changes no entry by more than the bound; none with the linear model by default."""
    import numpy as np

    from taoreg.inverse.optimizer import NONLINEAR_STEP_BOUND, _Phase
    from tests.inverse.test_gradient import two_organ_setup

    s = two_organ_setup(comm)
    p = s.problem
    assert Optimizer(p, log=lambda *a: None).step_bound == 0.0  # linear: no bound
    assert NONLINEAR_STEP_BOUND > 0
    opt = Optimizer(p, OptimizerSettings(step_bound=0.02), log=lambda *a: None)
    x = s.x0.copy()
    phase = _Phase(opt, x, s.params.is_E, "E", 1, joint=False)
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
