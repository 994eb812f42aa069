"""Load-model selection from the data: which walls carry loads, and in how many modes.

A user does not know which organs push.  The candidates are the walls that may carry a
pressure (roles.force: every organ unless `force_labels` names them), each with its first k
smoothest pressure distributions (walls.wall_modes), k in the levels of `pressure_modes`
(LEVELS up to it; k = 0: the wall carries no load, allowed only for walls the user did not
name).  A candidate A is such a k per wall; its parameters are the estimated material entries
and the chosen modes.

The screen is one Gauss-Newton linearization of the surface term at the initial guess x0
(problem.gauss_newton with the surface patches, one factor and n_E + n_c sensitivity
solves): with J the residuals' sensitivities, H = J^T W J and g = J^T W r (the patches'
scores summed),

    Phi_A = min over delta_A of  Phi0 + g.delta + 1/2 delta^T H delta,  delta_j = -x0_j off A

(the loads A leaves out set to zero, E always free), the least surface misfit A can reach to
first order.  The columns of a wall's modes in a pressure model come from its terms
(wall_columns, kept_columns: each wall's first k modes).  The criterion is the Bayesian information criterion over the surface's
independent patches (the cells of UNCERTAINTY_PATCH_MM that the E uncertainty also takes as
independent), with the contour uncertainty sigma as the residuals' scale:

    chi2_A = 2 Phi_A / (sigma^2 m),   m = (sum of the surface weights) / n_p,
    BIC_A  = chi2_A + k_A ln n_p,

k_A the number of parameters of A and n_p the number of patches; the least BIC wins (ties:
fewer parameters).  A mode that lowers chi2 by less than ln n_p (about 4 for a few tens of
patches: residuals below the contour uncertainty) is not told by the data and is left out.
Collective: every rank holds the same H and S, and so makes the same choice.

The screen linearizes E at E0, where a wall's load can stand in for a stiffness not reached
yet; the registration (taoreg.inverse.register.verified) checks its pick by fitting the best
candidate of fewer walls (fewer_walls, with_levels) from the first fit's E, and keeps the fit
of the lesser BIC at its end (fitted_bic: the same criterion, of the misfit reached).
"""
import re
from dataclasses import dataclass, replace
from itertools import product

import numpy as np

from .summary import UNCERTAINTY_PATCH_MM
from .walls import OUTER

# The numbers of modes a wall may keep (up to `pressure_modes`): 1 a uniform pressure, 4 and
# 9 its smooth variations (the partial load of the phantoms needs several; README).
LEVELS = (1, 4, 9)


@dataclass
class LoadChoice:
    """The screen's choice: levels {wall label: modes kept (0: no load)}, its predicted
    surface RMS (mm) and BIC, the full candidate's, the number of patches and every
    candidate as (levels, parameters, predicted RMS, BIC) in the order tried."""

    levels: dict
    rms_mm: float
    bic: float
    full_rms_mm: float
    full_bic: float
    patches: int
    table: tuple
    fitted: tuple = ()  # the fits that checked it: (levels, BIC at the fit's end) each

    def describe(self, names=None, lead="loads chosen from the data"):
        """One line: the walls kept with their modes, the walls left out, why."""
        from ..labels import label_name

        name = lambda l: "the outer boundary" if l == OUTER else label_name(l, names or {})  # noqa: E731
        kept = [f"{name(l)} {k} mode(s)" for l, k in self.levels.items() if k]
        off = [name(l) for l, k in self.levels.items() if not k]
        return (f"{lead}: {', '.join(kept)}" + (f"; no load on {', '.join(off)}" if off else "") +
                f" (least BIC over {len(self.table)} candidates on {self.patches} surface patches: predicted RMS "
                f"{self.rms_mm:.3g} mm, BIC {self.bic:.4g}; every wall in every mode: {self.full_rms_mm:.3g} mm, "
                f"BIC {self.full_bic:.4g})")


def wall_levels(modes, required):
    """The levels a wall may take: 0 (unless the user named it: required) and LEVELS up to
    `modes`, with `modes` itself."""
    levels = sorted({k for k in LEVELS if k <= modes} | {modes})
    return tuple(levels) if required else (0,) + tuple(levels)


def full_levels(settings, roles):
    """The levels of the full candidate: every loaded wall in `pressure_modes` modes, and the
    outer boundary (walls.OUTER) in `boundary_modes` when it is loaded."""
    levels = {l: settings.pressure_modes for l in roles.force}
    if settings.boundary_modes:
        levels[OUTER] = settings.boundary_modes
    return levels


def predicted_misfit(H, g, phi0, x0, free):
    """The least Phi of the quadratic model over the entries `free` (bool), the others moved
    to zero (delta = -x0 there): Phi0 + g.delta + delta^T H delta / 2."""
    delta = np.where(free, 0.0, -x0)
    fixed = ~free
    rhs = -(g[free] + H[np.ix_(free, fixed)] @ delta[fixed])
    delta[free] = np.linalg.lstsq(H[np.ix_(free, free)], rhs, rcond=1e-12)[0]
    return max(float(phi0 + g @ delta + 0.5 * delta @ H @ delta), 0.0)


def screen(problem, x0, sigma, walls, named=False):
    """Collective: the LoadChoice of the walls (wall_columns: {wall: its load entries'
    indices in the load model, per mode}) at x0, sigma the contour uncertainty (mm, > 0);
    named: the user named the organs' walls (`force_labels`), so each keeps a mode (the
    outer boundary may always go)."""
    p, comm = problem.params, problem.params.comm
    problem.objective(x0)  # the surface term's value and weights at x0
    surface = problem.misfit.surface
    phi0, weight = surface.value, float(surface.last[:, 1].sum())
    H, S = problem.gauss_newton(x0, "all", patch_mm=UNCERTAINTY_PATCH_MM)
    g = S.sum(axis=0)
    xa = comm.bcast(x0.getArray(readonly=True).copy() if comm.rank == 0 else None, root=0)
    x_all = np.concatenate([np.zeros(p.n_E), xa[p.n_E:]])  # E's entries are always free
    n_p = max(S.shape[0], 1)
    labels = list(walls)
    options = [wall_levels(len(walls[l]), named and l != OUTER) for l in labels]
    table = []
    for combo in product(*options):
        if not any(combo):
            continue
        free = np.zeros(len(x_all), dtype=bool)
        free[:p.n_E] = True
        for label, k in zip(labels, combo):
            free[p.n_E + np.asarray([j for mode in walls[label][:k] for j in mode], dtype=int)] = True
        phi = predicted_misfit(H, g, phi0, x_all, free)
        k_A = int(free.sum())
        table.append((dict(zip(labels, combo)), k_A, float(np.sqrt(2 * phi / weight)),
                      bic(phi, weight, sigma, n_p, k_A)))
    best = min(table, key=lambda row: (row[3], row[1]))
    full = max(table, key=lambda row: row[1])
    return LoadChoice(best[0], best[2], best[3], full[2], full[3], n_p, tuple(table))


def wall_columns(terms):
    """{wall: [[the indices of its terms of mode 0], [of mode 1], ...]} of a pressure model's
    terms (organ label, "mode{k}") or (walls.OUTER, "mode{k} x|y|z"), walls in the terms'
    order."""
    walls = {}
    for j, (wall, name) in enumerate(terms):
        k = int(re.match(r"mode(\d+)", name).group(1))
        modes = walls.setdefault(wall if wall == OUTER else int(wall), [])
        while len(modes) <= k:
            modes.append([])
        modes[k].append(j)
    return walls


def kept_columns(terms, levels):
    """The indices of the terms the levels keep (each wall's first k modes), in the model's order."""
    return sorted(j for wall, modes in wall_columns(terms).items() for mode in modes[:levels.get(wall, len(modes))]
                  for j in mode)


def with_levels(choice, levels):
    """The choice of another candidate of the same screen: its levels, predicted RMS and BIC."""
    row = next(r for r in choice.table if r[0] == levels)
    return replace(choice, levels=dict(levels), rms_mm=row[2], bic=row[3])


def fewer_walls(choice):
    """The levels of the least-BIC candidate that loads a strict subset of the choice's walls
    (None if the choice loads one wall)."""
    walls = {l for l, k in choice.levels.items() if k}
    rows = [row for row in choice.table if {l for l, k in row[0].items() if k} < walls]
    return min(rows, key=lambda row: (row[3], row[1]))[0] if rows else None


def bic(phi, weight, sigma, patches, k):
    """The criterion of a candidate of k parameters whose surface misfit is phi (mm^2), the
    surface weights summing to `weight`, over `patches` independent patches (> 0):
    2 phi / (sigma^2 m) + k ln n_p with m = weight / n_p."""
    return 2 * phi / (sigma * sigma * weight / patches) + k * np.log(patches)


def fitted_bic(problem, x, sigma, patches):
    """Collective: the BIC of a fit at x (the screen's criterion, of the surface misfit reached
    there rather than predicted)."""
    problem.objective(x)
    return surface_bic(problem, sigma, patches)


def surface_bic(problem, sigma, patches, share=1.0):
    """The criterion of the problem's parameters at its last evaluation, of that surface
    misfit times `share`.  Local."""
    surface = problem.misfit.surface
    k = problem.params.n_E + problem.params.loads.n_params
    return bic(surface.value * share, float(surface.last[:, 1].sum()), sigma, max(patches, 1), k)


def reachable_bic(problem, sigma, patches, rtol):
    """The least BIC a fit could still reach from the last evaluation of its problem (its
    surface misfit's) if that misfit fell by a further rtol (relative): the fit's rounds stop
    once a round improves Phi by at most rtol (taoreg.inverse.rounds).  Local."""
    return surface_bic(problem, sigma, patches, 1.0 - rtol)


def levels_record(levels):
    """The levels {wall: modes} as the history and its checkpoint keep them: [[wall, modes], ...]."""
    return [[str(w), int(k)] for w, k in levels.items()]


def levels_of_record(record):
    """The levels {wall: modes} of a history's record (levels_record)."""
    return {OUTER if w == OUTER else int(w): int(k) for w, k in record}
