"""The initial loads: their scale of least objective (taoreg.inverse.initial.best_scale)."""
import numpy as np
import pytest

from taoreg.inverse.initial import best_scale
from tests.inverse.test_gradient import tiny_setup

pytestmark = pytest.mark.mpi


def _scaled_loads(s, x, a):
    y = x.copy()
    y.getArray()[s.params.n_E_local:] *= a
    return y


@pytest.mark.parametrize("loads, smoothing, penalties", [("nodal", 1.0, (1e-4, 1e-4)), ("traction", 1e-3, (0.0, 0.0))])
def test_the_initial_loads_take_the_scale_of_least_objective(comm, loads, smoothing, penalties):
    s = tiny_setup(comm, loads=loads, traction_smoothing=smoothing)
    assert s.init_scale > 0.0
    # the force and energy penalties (quadratic in the loads, like the traction's prior)
    s.problem.alpha, s.problem.beta = penalties
    x = s.x0
    scales = np.linspace(0.0, 2.0, 11)
    # each scale's objective by its own forward solve, the penalties included
    phis = [s.problem.objective(_scaled_loads(s, x, a)) for a in scales]
    a = best_scale(s.problem, x, scales)
    assert a == scales[int(np.argmin(phis))] and 0.0 < a < 2.0
    assert s.problem.objective(x) == pytest.approx(min(phis), rel=1e-9)
    assert s.problem.best[0] == pytest.approx(min(phis), rel=1e-9)  # nothing remembered of the unscaled x
