"""A fit on the Galerkin model of the full model's solutions (taoreg.fem.galerkin), verified
by the full model in rounds.

K is solved only at the round points x_n; between them the optimizer (taoreg.inverse.
optimizer, unchanged: its phases, Gauss-Newton starts and line searches) runs on the Galerkin
model, whose solves cost two products with the basis V and a k x k Cholesky factor:

    x_0 := the fit's start;  Phi_0 := exact_point(x_0)
    round n:  x_n  --(the optimizer on the Galerkin model, to GALERKIN_RTOL)-->  x_{n+1}
              Phi_{n+1} := full_objective(x_{n+1})
              stop when Phi_n - Phi_{n+1} <= alternate_rtol Phi_n;  else exact_point(x_{n+1})

exact_point(x) solves the state u(x) and every parameter's Gauss-Newton column, K^-1 B_j
(loads) and -K^-1 K_r u (moduli), each the Galerkin solution where its residual passes
galerkin.CHECK_RTOL and the full one (which joins the basis) otherwise.  Once they lie in span
V the Galerkin model is exact at x: u is a combination of the load columns, and the Galerkin
adjoint (the K-orthogonal projection of the full one) gives dPhi/dc_j = (K^-1 B_j)^T dPhi/du
and dPhi/dE_r = -(K^-1 K_r u)^T dPhi/du exactly.  So each round starts from the full
model's Phi, gradient and Gauss-Newton matrix, and the rounds' stop is the optimizer's own
test of a cycle, on the full model's Phi (full_objective: the state alone; the columns
follow only when another round does).  The sd of E at the end is the Galerkin model's
(galerkin_model), within a round of an exact point.  The Galerkin fits are converged far beyond
it (GALERKIN_RTOL): where one ends is the Galerkin model's optimum, not a point of the
optimizer's path, which 1 and 2 ranks share to rounding.

A round whose end is worse in the full model than its start goes back to its start (the
basis holds the worse point's solutions now, and the next Galerkin fit knows better).  After
MAX_ROUNDS rounds, or once the basis is full, the fit goes on with the full model.
Collective.
"""
from contextlib import contextmanager
from dataclasses import replace


from .optimizer import WORSE_RTOL

__all__ = ["fit", "checked", "galerkin_model", "exact_point", "full_objective", "MAX_ROUNDS", "GALERKIN_RTOL"]

MAX_ROUNDS = 6
# The Galerkin fits' alternate_rtol: they cost no solve of K, so they are converged far
# beyond the full model's rounds' test (alternate_rtol), and where they end is the Galerkin
# model's optimum, not a point of the optimizer's path (1 and 2 ranks agree on it).
GALERKIN_RTOL = 1e-10


def galerkin_of(problem):
    """The problem's Galerkin basis, None when its forward model has none."""
    return getattr(problem.forward, "galerkin", None)


def fit(opt, x, log, give_up=None):
    """opt.run(x), on the Galerkin model in rounds when the problem's forward model has a
    basis (otherwise the full model throughout); returns the stop reason, with opt.converged
    and opt.stop_reason set.  give_up(): called after each round's full objective (the
    problem's misfit holds its terms), a reason to stop there unconverged, or None to go on
    (the check by fitting's: a fit that can no longer win).  Collective."""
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
        galerkin_run(opt, x, basis, n)
        new = full_objective(problem, x)
        log(f"taoreg: round {n}: the full model at the Galerkin fit's end: Phi {new:.6e} mm^2 (from {phi:.6e}); "
            f"{basis.size} solutions in the basis, {basis.solves} Galerkin solves")
        if new > phi * (1.0 + WORSE_RTOL):
            exact_point(problem, x)  # so that the next Galerkin fit knows this point ...
            start.copy(x)  # ... and starts from x_n again
            start.destroy()
            continue
        start.destroy()
        why = give_up() if give_up is not None else None
        if why is not None:
            opt.converged = False
            opt.stop_reason = f"round {n}: {why}"
            log(f"taoreg: {opt.stop_reason}")
            return opt.stop_reason
        if phi - new <= rtol * phi:
            return settled(opt, f"round {n}: the full model's objective at the Galerkin fit's end improved by "
                                f"{(phi - new) / max(phi, 1e-300):.2e} (relative), below `alternate_rtol` {rtol:g}: "
                                f"converged")
        exact_point(problem, x)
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


def galerkin_run(opt, x, basis, n):
    """opt.run(x) with every solve on the Galerkin basis, to the tolerance GALERKIN_RTOL, its
    history's records marked as round n's (`round`: Phi of the Galerkin model)."""
    basis.active = True
    opt.galerkin_round = n
    settings = opt.settings
    opt.settings = replace(settings, alternate_rtol=min(settings.alternate_rtol, GALERKIN_RTOL))
    try:
        return opt.run(x)
    finally:
        basis.active = False
        opt.galerkin_round = 0
        opt.settings = settings
        opt.resume = None  # a checkpoint's place is behind the first run


@contextmanager
def checked(problem):
    """Inside the block, each of the problem's solves is the Galerkin one where its residual
    passes galerkin.CHECK_RTOL, and the full one otherwise (which joins the basis): a state
    near the last factor's E by CG on that factor (the lag rule), a batch of columns with a
    factor of its own K made at its first solve of K, if any.  The full model exactly, to
    that tolerance; without a basis, the full model."""
    basis = galerkin_of(problem)
    if basis is None:
        yield
        return
    fw = problem.forward
    basis.active = basis.checked = True
    fw.solver.lag(True)
    try:
        yield
    finally:
        basis.active = basis.checked = False
        fw.solver.lag(False)
        fw.refresh_pending = False


@contextmanager
def galerkin_model(problem):
    """Inside the block, the problem's solves are the Galerkin model's (no solve of K): for the
    sd of E at a fit's end, within a round of a point where the model is exact (on hard 1,
    case 2, gravity 2, boundary 1, lung-like 1 and probe 1 within 6e-4 of the full model's,
    docs/performance.md); the full model without a basis."""
    basis = galerkin_of(problem)
    if basis is None:
        yield
        return
    basis.active = True
    try:
        yield
    finally:
        basis.active = False


def full_objective(problem, x):
    """Collective: the full model's Phi at x (checked: no solve where the basis holds the state)."""
    with checked(problem):
        return problem.objective(x)


def exact_point(problem, x):
    """Collective: the full model's Phi at x, with its state and every parameter's
    Gauss-Newton column (block "all") in the basis (checked: the columns it holds already,
    such as the screen's at E0, cost no solve).  The Galerkin model is exact at x from then
    on, to galerkin.CHECK_RTOL."""
    with checked(problem):
        phi = problem.objective(x)
        problem.gauss_newton(x, "all")
    return phi
