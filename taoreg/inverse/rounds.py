"""A fit on the Galerkin model of the full model's solutions (taoreg.fem.galerkin), verified
by the full model in rounds.

The full model is solved only at the round points x_n; between them the optimizer
(taoreg.inverse.optimizer, unchanged: its phases, Gauss-Newton starts and line searches)
runs on the Galerkin model, which costs no solve of K:

    round n:  at x_n, the state u(x_n) and the Gauss-Newton columns of every parameter,
              K^-1 B_j (loads) and -K^-1 K_r u (moduli): one factorization, k + 1 solves,
              all added to the basis;
              the optimizer on the Galerkin model from x_n  ->  x_{n+1}.

With those columns in the basis the Galerkin model is exact at x_n: u is a combination of
the load columns, and dPhi/dc_j = (K^-1 B_j)^T dPhi/du and dPhi/dE_r = -(K^-1 K_r u)^T
dPhi/du hold for the Galerkin adjoint as soon as the columns lie in span V (its adjoint is
the K-orthogonal projection of the full one).  So the Gauss-Newton start at x_n is the full
model's, and the rounds stop when

- the optimizer leaves x_n where it is: the full model's Gauss-Newton model predicts a
  decrease of at most alternate_rtol there, as the full fit's test would say; or
- the full Phi at x_{n+1} is below Phi(x_n) by at most alternate_rtol (relative), the
  optimizer's own test of a cycle; x_{n+1}'s columns are in the basis then, so the final
  state and the sd of E are exact there too (finish solves the state once more).

A round whose x_{n+1} is worse in the full model than x_n starts the next round from x_n
again (the basis holds x_{n+1}'s solutions now).  After MAX_ROUNDS rounds, or once the
basis is full, the fit goes on with the full model.  Collective.
"""
from contextlib import contextmanager
from dataclasses import replace

import numpy as np

from .optimizer import WORSE_RTOL

__all__ = ["fit", "galerkin_where_exact", "MAX_ROUNDS"]

MAX_ROUNDS = 6
# The Galerkin fits' alternate_rtol: they cost no solve of K, so they are converged far
# beyond the full model's rounds' test (alternate_rtol), and where they end is the Galerkin
# model's optimum, not a point of the optimizer's path (1 and 2 ranks agree on it).
GALERKIN_RTOL = 1e-10


def galerkin_of(problem):
    """The problem's Galerkin basis, None when its forward model has none."""
    return getattr(problem.forward, "galerkin", None)


def fit(opt, x, log):
    """opt.run(x), on the Galerkin model in rounds when the problem's forward model has a
    basis (otherwise the full model throughout); returns the stop reason, with opt.converged
    and opt.stop_reason set.  Collective."""
    problem = opt.problem
    basis = galerkin_of(problem)
    if basis is None:
        return opt.run(x)
    rtol = opt.settings.alternate_rtol
    phi = exact_point(problem, x)
    for n in range(1, MAX_ROUNDS + 1):
        if basis.full:
            break
        start = x.copy()
        galerkin_run(opt, x, basis)
        new = exact_point(problem, x)
        log(f"taoreg: round {n}: the full model at the Galerkin fit's end: Phi {new:.6e} mm^2 (from {phi:.6e}); "
            f"{basis.size} solutions in the basis, {basis.solves} Galerkin solves")
        if new > phi * (1.0 + WORSE_RTOL):
            start.copy(x)  # back to x_n: the next round's Galerkin model also holds x_{n+1}
            start.destroy()
            exact_point(problem, x)
            continue
        start.destroy()
        if phi - new <= rtol * phi:
            return settled(opt, f"round {n}: the full model's objective at the Galerkin fit's end improved by "
                                f"{(phi - new) / max(phi, 1e-300):.2e} (relative), below `alternate_rtol` {rtol:g}: "
                                f"converged")
        phi = new
    log(f"taoreg: the Galerkin rounds did not settle ({basis.size} solutions): going on with the full model")
    return opt.run(x)


def settled(opt, reason):
    """The stop of rounds that settled: converged unless the last Galerkin fit failed."""
    if opt.converged:
        opt.stop_reason = reason
    else:
        opt.stop_reason = f"{reason}; but the last Galerkin fit did not converge: {opt.stop_reason}"
    return opt.stop_reason


def galerkin_run(opt, x, basis):
    """opt.run(x) with every solve on the Galerkin basis, to the tolerance GALERKIN_RTOL."""
    basis.active = True
    settings = opt.settings
    opt.settings = replace(settings, alternate_rtol=min(settings.alternate_rtol, GALERKIN_RTOL))
    try:
        return opt.run(x)
    finally:
        basis.active = False
        opt.settings = settings
        opt.resume = None  # a checkpoint's place is behind the first run


def exact_point(problem, x):
    """Collective: the full model's Phi at x, with its state and every parameter's
    Gauss-Newton column (block "all") in the basis: each solve is the Galerkin one where its
    residual passes (galerkin.CHECK_RTOL; the columns the basis holds already, such as the
    screen's at E0) and the full one otherwise, which joins the basis.  The Galerkin model is
    exact at x from then on, to that tolerance (exact_at)."""
    basis = galerkin_of(problem)
    basis.active = basis.checked = True
    try:
        phi = problem.objective(x)
        problem.gauss_newton(x, "all")
    finally:
        basis.active = basis.checked = False
    if problem.galerkin_exact is not None:
        problem.galerkin_exact.destroy()
    problem.galerkin_exact = x.copy()
    return phi


def exact_at(problem, x):
    """Whether the Galerkin model is exact at x: its last exact_point (collective)."""
    return problem.galerkin_exact is not None and same(problem.params.comm, x, problem.galerkin_exact)


@contextmanager
def galerkin_where_exact(problem, x):
    """Solve on the Galerkin model inside the block when it is exact at x (the sd of E at the
    fit's end: its Gauss-Newton columns are there already), on the full model otherwise."""
    basis = galerkin_of(problem)
    on = basis is not None and exact_at(problem, x)
    if on:
        basis.active = True
    try:
        yield
    finally:
        if on:
            basis.active = False


def same(comm, a, b):
    """Whether the distributed Vecs a and b are equal on every rank."""
    return not comm.allreduce(bool(np.any(a.getArray(readonly=True) != b.getArray(readonly=True))))
