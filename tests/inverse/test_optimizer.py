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


def test_a_line_search_failure_restarts_once_and_is_no_convergence(comm):
    """A cycle that ends in a failed line search below alternate_rtol is followed by one
    restart; a second in a row stops the run, not converged."""
    s = tiny_setup(comm)
    lines = []
    opt = Optimizer(s.problem, OptimizerSettings(alternate_its=2, alternate_cycles=6, rms_tol=0.0),
                    log=lambda text: lines.append(str(text)))
    cycles = []

    def phase(x, iset, name, cycle, max_it, joint=False):
        cycles.append(cycle)
        return "DIVERGED_LS_FAILURE"  # at the point it started from: no improvement

    opt._phase = phase
    x = s.x0.copy()
    stop = opt.run(x)
    assert sorted(set(cycles)) == [1, 2]
    assert any("restarting after the line-search failure (cycle 2)" in t for t in lines)
    assert not opt.converged and stop.startswith("cycle 2 improved") and "DIVERGED_LS_FAILURE" in stop
    opt.destroy()
