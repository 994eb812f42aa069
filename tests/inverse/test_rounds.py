"""The fit on the Galerkin model, verified by the full model in rounds (taoreg.inverse.rounds):
exact at its round points, a consistent gradient between them, and the full fit's answer in
fewer solves, on 1 and 2 ranks; and, on the full model's run the comparison makes, the
optimizer's stop by its Gauss-Newton model."""
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from taoreg.inverse.gradcheck import taylor_test
from taoreg.inverse.rounds import checked, exact_point
from tests.helpers.cases import finished
from tests.helpers.cli import env, run_taoreg
from tests.inverse.test_gradient import perturbed_point, tiny_setup


def rel(a, b):
    d = a.copy()
    d.axpy(-1.0, b)
    return d.norm() / b.norm()


@pytest.mark.mpi
def test_at_a_round_point_the_galerkin_model_is_the_full_one(comm):
    s = tiny_setup(comm, loads="pressure", pressure_modes=4)
    p, basis = s.problem, s.problem.forward.galerkin
    assert basis is not None  # pressures and the linear material: the fits are reduced
    x, _ = perturbed_point(s)
    y, _ = perturbed_point(s, seed=5)
    g = x.duplicate()
    basis.active = True  # away from any round point first: an approximation only
    phi_y = p.objective_gradient(y, g)
    gy = g.copy()
    basis.active = False
    assert p.objective_gradient(y, g) != pytest.approx(phi_y, rel=1e-6) and rel(gy, g) > 1e-3
    phi = p.objective_gradient(x, g)
    gf, H = g.copy(), p.gauss_newton(x, "all")
    assert exact_point(p, x) == pytest.approx(phi, rel=1e-12)
    with checked(p):
        assert basis.active
        solves = p.forward.solver.solves
        assert p.objective_gradient(x, g) == pytest.approx(phi, rel=1e-10)
        Hg = p.gauss_newton(x, "all")
        assert p.forward.solver.solves == solves  # no solve of K: every solution passes the check
    assert not basis.active
    assert rel(g, gf) < 1e-6 and np.abs(Hg - H).max() < 1e-4 * np.abs(H).max()


@pytest.mark.mpi
def test_the_galerkin_gradient_is_its_objective_s(comm):
    s = tiny_setup(comm, loads="pressure", pressure_modes=4)
    basis = s.problem.forward.galerkin
    x, dx = perturbed_point(s)
    basis.active = True  # a basis of the set-up's few solutions: far from the full model, but consistent
    try:
        eps, rem, rates = taylor_test(s.problem, x, dx, eps0=0.05, steps=5)
    finally:
        basis.active = False
    assert rem[0] > 1e-10 and np.all(rates >= 1.9), rates


ARGS = ["-taoreg_loads", "pressure", "-taoreg_force_labels", "3,4", "-taoreg_alternate_cycles", "10"]


@pytest.fixture(scope="module")
def rounds_run(case, tmp_path_factory):
    """The phantom case with pressures, on the Galerkin rounds (the default): (stdout, summary)."""
    folder = tmp_path_factory.mktemp("rounds") / "out"
    r = run_taoreg(case + ARGS + ["-taoreg_output", str(folder)])
    return r.stdout, finished(r, folder)


@pytest.fixture(scope="module")
def full_run(case, tmp_path_factory):
    """The same on the full model (`galerkin` 0): (stdout, summary)."""
    folder = tmp_path_factory.mktemp("full") / "out"
    r = run_taoreg(case + ARGS + ["-taoreg_galerkin", "0", "-taoreg_output", str(folder)])
    return r.stdout, finished(r, folder)


def test_the_rounds_reach_the_full_fit_in_fewer_solves(rounds_run, full_run):
    stdout, g = rounds_run
    assert "round 1: the full model at the Galerkin fit's end" in stdout
    assert "round 1: the full model" not in full_run[0]
    f = full_run[1]
    assert g["converged"] and "round" in g["stop_reason"] and "galerkin" not in f
    assert g["galerkin"]["rounds"] >= 2 and g["galerkin"]["basis_vectors"] > 0 and g["galerkin"]["galerkin_solves"] > 0
    assert g["objective"] <= f["objective"] * (1 + 1e-3)
    for label in ("2", "3", "4"):
        assert g["E"][label] == pytest.approx(f["E"][label], rel=0.02)
    solves = lambda s: s["forward_solves"] + s["adjoint_solves"] + s["sensitivity_solves"]  # noqa: E731
    assert solves(g) < 0.7 * solves(f), (solves(g), solves(f))
    assert g["solver"]["setups"] < f["solver"]["setups"]


def test_a_joint_cycle_with_nothing_to_gain_is_not_run(case, full_run, tmp_path, taoreg_cli):
    """The optimizer on the full model, pressures and E jointly: once the Gauss-Newton model
    predicts less than alternate_rtol, the run stops at that cycle's start, as good as running
    on, in fewer solves."""
    s = full_run[1]
    assert "the Gauss-Newton model predicts a decrease of at most" in s["stop_reason"] and s["converged"]
    assert s["phases"][-1]["reason"] == "CONVERGED_GAUSS_NEWTON_MODEL"
    on = tmp_path / "on"
    s0 = finished(taoreg_cli(case + ARGS + ["-taoreg_galerkin", "0", "-taoreg_alternate_rtol", "0",
                                            "-taoreg_output", str(on)]), on)
    assert s["objective"] <= s0["objective"] * (1 + 1e-3)
    assert s["forward_solves"] + s["sensitivity_solves"] < s0["forward_solves"] + s0["sensitivity_solves"]


def test_a_killed_run_resumes_to_the_same_optimum(case, rounds_run, tmp_path, taoreg_cli):
    """Killed at its first checkpoint, the resumed run starts a new basis from the
    checkpoint's point and ends where the uninterrupted one does, to the rounds' tolerance."""
    out = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "taoreg", *case, *ARGS, "-taoreg_output", str(out)], env=env(),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ckpt = out / "checkpoint.h5"
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None and not ckpt.exists():
        time.sleep(0.01)
    assert proc.poll() is None, "the run ended before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    resumed = taoreg_cli(case + ARGS + ["-taoreg_output", str(out), "-taoreg_restart", str(ckpt)])
    b = finished(resumed, out)
    assert "resuming" in resumed.stdout and "round 1: the full model" in resumed.stdout
    a = rounds_run[1]
    assert b["converged"] and b["objective"] == pytest.approx(a["objective"], rel=1e-3)
    for k in a["E"]:
        assert b["E"][k] == pytest.approx(a["E"][k], rel=0.02)


@pytest.mark.mpi
def test_the_sd_of_E_near_a_round_point_is_the_full_model_s(comm):
    from taoreg.inverse.rounds import galerkin_model
    from taoreg.inverse.summary import E_uncertainty

    s = tiny_setup(comm, loads="pressure", pressure_modes=4)
    p = s.problem
    x, dx = perturbed_point(s)
    exact_point(p, x)
    x.axpy(0.02, dx)  # a step past the round point, as a fit's last round takes
    p.objective(x)
    with galerkin_model(p):
        solves = p.forward.solver.solves
        sd_g = E_uncertainty(comm, p, x, 0.1)
        assert p.forward.solver.solves == solves
    sd = E_uncertainty(comm, p, x, 0.1)
    assert np.all(sd > 0) and np.all(np.abs(sd_g / sd - 1) < 1e-2), (sd_g, sd)
