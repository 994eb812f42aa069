"""The summary of a finished registration: what summary.json holds, and the statistics it needs.

E_uncertainty: the standard deviations of the estimated material entries (kPa, and the
Poisson ratios); map_folding: how many tetrahedra the FE map inverts; registration_summary:
the summary itself, with the data terms' values, the estimated pressures, where the
solver's time went, and which estimates the data determine (determined_summary, by the
rule of taoreg.inverse.determined).  Collective unless said: every rank gets the same numbers.
"""
import time

import numpy as np

from ..errors import plain
from ..fem.element import deformation_jacobians
from ..parallel import peak_rss_mb
from .walls import OUTER

# Surface patches (mm) whose contour errors are taken as independent of each other in the
# uncertainty of E (E_uncertainty): larger than the correlation of segmentation errors
# (a few voxels) and of a mesh's facets, small enough for tens of patches per organ.
UNCERTAINTY_PATCH_MM = 10.0


def registration_summary(comm, s, opt, x, mesh, settings, started, *, phi, rms_after, E, E_sd, nu, nu_sd, folding,
                         stop, why=None):
    """The summary of a registration (summary.json) at its final parameters x: s its Setup,
    opt its Optimizer, phi its objective (mm^2), rms_after {label: RMS surface distance (mm)},
    E (kPa) and nu per label, E_sd and nu_sd of the estimated ones (E_uncertainty), folding
    map_folding's, stop the reason it stopped, why per material entry the reason the data
    do not determine it (None: they do; taoreg.inverse.determined).

    Of the estimates: `determined` {label: bool} per estimated E, `undetermined` {label: why
    not, e.g. "at the lower bound 0.1 kPa"}, E_sd null for an undetermined one;
    `poisson_determined`, `poisson_undetermined` and poisson_sd alike for the Poisson ratios;
    `held`, `held_poisson`: the labels a refit (`undetermined` refit) held at E0 (nu0)."""
    model, misfit, params, problem, roles = s.model, s.misfit, s.params, s.problem, s.roles
    labels = model.labels
    return dict(
        mode="register", mesh=mesh.source if comm.rank == 0 else None, ranks=comm.size,
        E={str(int(l)): float(e) for l, e in zip(labels, E)},
        estimated=[int(l) for l in roles.estimate], tissue_label=roles.tissue,
        **determined_summary(params, labels, E_sd, nu_sd, why or [None] * params.n_E),
        poisson={str(int(l)): float(v) for l, v in zip(labels, nu)},
        estimated_poisson=[int(labels[r]) for r in params.est_nu],
        objective=phi, **data_summary(misfit), surface_rms_mm={str(l): v for l, v in rms_after.items()},
        contour_uncertainty_mm=settings.contour_uncertainty or 0.0,
        surface_rms_before_mm={str(l): v for l, v in s.rms_before.items()}, initial_load_scale=s.init_scale,
        iterations=sum(1 for h in opt.history if h["iteration"] > 0),
        forward_solves=problem.forward_solves, adjoint_solves=problem.adjoint_solves,
        sensitivity_solves=problem.sensitivity_solves, material=settings.model.material,
        # a nonlinear model's forward solves are Newton solves: their iterations, all told
        **({"newton_iterations": int(model.newton_iterations)} if model.nonlinear else {}),
        load_model=params.loads.kind, force_parameters=params.loads.n_params, force_scale_mN=params.force_scale,
        **load_summary(comm, params, x), **selection_summary(s.load_choice), stop_reason=plain(stop),
        converged=bool(opt.converged), solver_failure=bool(opt.solver_failure),
        physically_valid=folding["inverted_elements"] == 0, **folding,
        phases=[dict(phase=p, cycle=c, reason=r) for p, c, r in opt.reasons],
        solver_iterations=model.solver.iterations, solver=solver_summary(model.solver, model.solver_choice),
        **galerkin_summary(getattr(model, "galerkin", None), opt.history),
        time_s=time.perf_counter() - started, timing=s.timing,
        peak_rss_mb=comm.allreduce(peak_rss_mb()))


def determined_summary(params, labels, E_sd, nu_sd, why):
    """The summary's entries of the estimates' standard deviations and whether the data
    determine them (registration_summary): sd null where they do not."""
    out = {}
    for kind, key, rows, sd, first in (("E", "", params.est, E_sd, 0),
                                       ("nu", "poisson_", params.est_nu, nu_sd, len(params.est))):
        ks = {str(int(labels[r])): first + k for k, r in enumerate(rows)}
        out[f"{kind}_sd" if kind == "E" else "poisson_sd"] = {
            l: None if why[k] is not None else float(sd[k - first]) for l, k in ks.items()}
        out[f"{key}determined"] = {l: why[k] is None for l, k in ks.items()}
        out[f"{key}undetermined"] = {l: why[k] for l, k in ks.items() if why[k] is not None}
        out["held" if kind == "E" else "held_poisson"] = [int(l) for l, k in ks.items() if k in params.held]
    return out


def data_summary(misfit):
    """The summary's entries of the data terms: each term's Phi (mm^2), the pairs' distances."""
    if not misfit.terms:
        return {}
    out = dict(objective_terms=misfit.values)
    for t in misfit.terms:
        if t.name == "landmark_pairs":
            out["landmark_pair_distances_mm"] = [float(d) for d in t.distances]
    return out


def E_uncertainty(comm, problem, x, contour_uncertainty):
    """Standard deviations of the material entries (params.materials: the estimated E in kPa,
    then the estimated Poisson ratios; NaN for one held at its initial value, whose value is
    then given, not estimated, and the others' conditional on it), on every rank.

    From the Gauss-Newton matrix H of Phi at x (in E, and in the loads too when the load
    model has few parameters, so that their correlation with E counts), the larger of

    - the sandwich (cluster-robust) covariance H^-1 (sum_p s_p s_p^T) H^-1, with s_p the
      residuals' score over surface patch p of UNCERTAINTY_PATCH_MM: it takes the residuals
      as they are, correlated along a surface and with whatever the model misses, and
      assumes only that patches that far apart err independently;
    - contour_uncertainty^2 H^-1: what contours known to that RMS alone would leave.
    """
    p = problem.params
    if p.n_E == 0:
        return np.zeros(0)
    H, S = problem.gauss_newton(x, "all" if p.loads.small else "E", patch_mm=UNCERTAINTY_PATCH_MM)
    free = np.array([k for k in range(len(H)) if k not in p.held], dtype=int)  # a held entry is no estimate
    H, S = H[np.ix_(free, free)], S[:, free]
    Hi = np.linalg.pinv(H)
    sandwich = Hi @ (S.T @ S) @ Hi
    var = np.maximum(np.diag(sandwich), contour_uncertainty ** 2 * np.diag(Hi))
    sd = np.full(p.n_E, np.nan)
    materials = free < p.n_E
    sd[free[materials]] = np.sqrt(np.maximum(var[materials], 0.0))
    return sd * p.material_scale


def map_folding(mesh, U):
    """Rank 0: the FE map's smallest det(I + grad u) and how many tetrahedra it inverts."""
    dets = deformation_jacobians(mesh.points, mesh.tets, U)
    return dict(min_jacobian=float(dets.min()), inverted_elements=int(np.sum(dets <= 0)))


def load_summary(comm, params, x):
    """The estimated pressures (kPa) per organ and term, of a pressure load model, and the
    outer boundary's traction modes (kPa) when it has them (organ "outer", `boundary_modes`)."""
    loads = params.loads
    if loads.kind != "pressure":
        return {}
    c = comm.bcast(params.load_values(x) if comm.rank == 0 else None, root=0)
    out = {}
    for (organ, term), value in zip(loads.terms, c):
        out.setdefault(str(organ), {})[term] = float(value)
    outer = out.pop(OUTER, None)
    return dict(pressure_kPa=out, **({} if outer is None else {"outer_traction_kPa": outer}))


def selection_summary(choice):
    """The load selection's entry: the modes kept per wall (0: no load), the predicted RMS and
    BIC of the choice and of every wall in every mode, the patches counted, every candidate."""
    if choice is None:
        return {}
    return dict(load_selection=dict(modes={str(l): int(k) for l, k in choice.levels.items()},
                                    predicted_rms_mm=choice.rms_mm, bic=choice.bic,
                                    full_predicted_rms_mm=choice.full_rms_mm, full_bic=choice.full_bic,
                                    patches=choice.patches,
                                    fitted=[dict(modes={str(l): int(k) for l, k in levels.items()}, bic=bic)
                                            for levels, bic in choice.fitted],
                                    candidates=[dict(modes={str(l): int(k) for l, k in levels.items()},
                                                     parameters=n, predicted_rms_mm=rms, bic=bic)
                                                for levels, n, rms, bic in choice.table]))


def galerkin_summary(basis, history):
    """The fits on the Galerkin model (taoreg.inverse.rounds): the basis's size, its solves
    and the rounds the history went through ({} without a basis)."""
    if basis is None:
        return {}
    return dict(galerkin=dict(basis_vectors=basis.size, galerkin_solves=basis.solves,
                              rounds=sum(1 for h in history  # each Galerkin fit's first record
                                         if h.get("round", 0) and h["iteration"] == 0 and h["cycle"] == 1)))


def solver_summary(solver, choice=None):
    """Where the solver's time went: preconditioner set-ups (factorizations) against solves;
    choice: why this solver (ForwardModel.solver_choice)."""
    ksp = solver.ksp
    return dict(ksp=ksp.getType(), pc=ksp.getPC().getType(), choice=choice, setups=solver.rebuilds,
                setup_s=solver.setup_seconds, solves=solver.solves, solve_s=solver.seconds,
                iterations=solver.iterations)
