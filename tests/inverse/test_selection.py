"""The load selection (taoreg.inverse.selection): the quadratic model's least misfit over a
subset, the candidates' levels and columns, and on a phantom case whose truth loads one wall
only, that the screen keeps that wall and drops the others."""
import os

import numpy as np
import pytest

from taoreg.inverse.selection import bic, kept_columns, predicted_misfit, reachable_bic, wall_columns, wall_levels
from taoreg.inverse.walls import OUTER
from tests.helpers.cases import P, finished, make_case, summary


def test_predicted_misfit_is_the_least_squares_fit_of_the_free_entries():
    rng = np.random.default_rng(3)
    J, r = rng.normal(size=(40, 7)), rng.normal(size=40)
    x0 = rng.normal(size=7)
    H, g, phi0 = J.T @ J, J.T @ r, 0.5 * r @ r  # Phi(x0 + delta) = |r + J delta|^2 / 2
    free = np.array([True, True, False, True, False, False, True])
    delta = -x0.copy()
    A = J[:, free]
    delta[free] = np.linalg.lstsq(A, -(r + J[:, ~free] @ delta[~free]), rcond=None)[0]
    assert np.isclose(predicted_misfit(H, g, phi0, x0, free), 0.5 * np.sum((r + J @ delta) ** 2))
    # more freedom never predicts more misfit
    assert predicted_misfit(H, g, phi0, x0, np.ones(7, bool)) <= predicted_misfit(H, g, phi0, x0, free)


def test_levels_and_columns():
    assert wall_levels(9, required=False) == (0, 1, 4, 9)
    assert wall_levels(9, required=True) == (1, 4, 9)
    assert wall_levels(6, required=False) == (0, 1, 4, 6)
    assert wall_levels(1, required=True) == (1,)
    terms = ([(3, f"mode{k}") for k in range(4)] + [(4, f"mode{k}") for k in range(4)] +
             [(OUTER, f"mode{k} {d}") for k in range(2) for d in "xyz"])
    assert wall_columns(terms) == {3: [[0], [1], [2], [3]], 4: [[4], [5], [6], [7]],
                                   OUTER: [[8, 9, 10], [11, 12, 13]]}
    assert kept_columns(terms, {3: 1, 4: 4, OUTER: 0}) == [0, 4, 5, 6, 7]
    assert kept_columns(terms, {3: 0, 4: 1, OUTER: 1}) == [4, 8, 9, 10]


def test_the_selection_keeps_the_wall_the_truth_loads(tmp_path_factory, taoreg_cli):
    """A pressure on the bladder alone in the truth (a finer mesh): the selection loads that
    wall and no other, and the fit with its choice reaches the surfaces.  (The screen at E0
    picks the prostate too; the fit of fewer walls, from the fitted E, corrects it.)"""
    loaded = (P.BLADDER,)
    folder = str(tmp_path_factory.mktemp("select"))
    args = make_case(folder, 4.0, 6.0, {label: 20.0 for label in loaded})
    out = os.path.join(folder, "out")
    r = taoreg_cli(args + ["-taoreg_loads", "pressure", "-taoreg_contour_uncertainty", "0.2",
                           "-taoreg_output", out, "-taoreg_alternate_cycles", "3"])
    finished(r, out)
    s = summary(out)
    modes = s["load_selection"]["modes"]
    assert {int(l) for l, k in modes.items() if k} == set(loaded), modes
    assert "loads chosen from the data" in r.stdout
    assert max(s["surface_rms_mm"].values()) < 0.5, s["surface_rms_mm"]
    # the screen's pick is the least BIC of the table; when a candidate of fewer walls was fitted
    # to check it, the fit kept is the one of the lesser fitted BIC
    sel = s["load_selection"]
    best = min(sel["candidates"], key=lambda c: c["bic"])
    fitted = sel["fitted"]
    assert (fitted[0]["modes"] if fitted else modes) == best["modes"]
    if fitted:
        assert min(fitted, key=lambda f: f["bic"])["modes"] == modes
    # resumed from its checkpoint, the run fits with the walls it had moved to
    again = os.path.join(folder, "again")
    r = taoreg_cli(args + ["-taoreg_loads", "pressure", "-taoreg_contour_uncertainty", "0.2",
                           "-taoreg_output", again, "-taoreg_alternate_cycles", "3",
                           "-taoreg_restart", os.path.join(out, "checkpoint.h5")])
    s2 = finished(r, again)
    assert s2["load_selection"]["modes"] == modes and s2["force_parameters"] == s["force_parameters"]
    assert abs(s2["objective"] / s["objective"] - 1) < 0.01


def test_the_reachable_bic_is_the_fitted_one_less_a_further_rtol_of_misfit():
    from types import SimpleNamespace

    surface = SimpleNamespace(value=40.0, last=np.array([[30.0, 70.0], [10.0, 50.0]]))
    problem = SimpleNamespace(misfit=SimpleNamespace(surface=surface), params=SimpleNamespace(
        n_E=3, loads=SimpleNamespace(n_params=5)))
    fitted = bic(40.0, 120.0, 0.5, 30, 8)
    reachable = reachable_bic(problem, 0.5, 30, 1e-3)
    assert reachable == pytest.approx(bic(40.0 * (1 - 1e-3), 120.0, 0.5, 30, 8), rel=1e-14)
    assert fitted - reachable == pytest.approx(1e-3 * (fitted - 8 * np.log(30)), rel=1e-12)


def test_a_check_that_can_no_longer_win_is_given_up(tmp_path_factory, taoreg_cli):
    """The bladder and, harder, the rectum push in the truth: the check's fit without the
    bladder cannot reach the first fit's BIC, and stops after its first Galerkin round (its
    BIC, recorded, is the larger); the walls kept include both."""
    folder = str(tmp_path_factory.mktemp("giveup"))
    args = make_case(folder, 4.0, 6.0, {P.BLADDER: 20.0, P.RECTUM: 40.0})
    out = os.path.join(folder, "out")
    r = taoreg_cli(args + ["-taoreg_loads", "pressure", "-taoreg_contour_uncertainty", "0.2",
                           "-taoreg_output", out, "-taoreg_alternate_cycles", "5"])
    s = finished(r, out)
    assert "round 1: the check's fit can no longer win" in r.stdout
    sel = s["load_selection"]
    assert {int(l) for l, k in sel["modes"].items() if k} >= {P.BLADDER, P.RECTUM}, sel["modes"]
    first, check = sel["fitted"]
    assert check["bic"] > first["bic"] and s["converged"]
