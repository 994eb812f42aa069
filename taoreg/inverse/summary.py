"""The summary of a finished registration: what summary.json holds, and the statistics it needs.

E_uncertainty: the standard deviations of the estimated material entries (kPa, and the
Poisson ratios); map_folding: how many tetrahedra the FE map inverts; registration_summary:
the summary itself, with the data terms' values, the estimated pressures and where the
solver's time went.  Collective unless said: every rank gets the same numbers.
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
                         stop):
    """The summary of a registration (summary.json) at its final parameters x: s its Setup,
    opt its Optimizer, phi its objective (mm^2), rms_after {label: RMS surface distance (mm)},
    E (kPa) and nu per label, E_sd and nu_sd of the estimated ones (E_uncertainty), folding
    map_folding's, stop the reason it stopped."""
    model, misfit, params, problem, roles = s.model, s.misfit, s.params, s.problem, s.roles
    labels = model.labels
    return dict(
        mode="register", mesh=mesh.source if comm.rank == 0 else None, ranks=comm.size,
        E={str(int(l)): float(e) for l, e in zip(labels, E)},
        estimated=[int(l) for l in roles.estimate], tissue_label=roles.tissue,
        E_sd={str(int(labels[r])): float(E_sd[k]) for k, r in enumerate(params.est)},
        poisson={str(int(l)): float(v) for l, v in zip(labels, nu)},
        estimated_poisson=[int(labels[r]) for r in params.est_nu],
        poisson_sd={str(int(labels[r])): float(nu_sd[k]) for k, r in enumerate(params.est_nu)},
        objective=phi, **data_summary(misfit), surface_rms_mm={str(l): v for l, v in rms_after.items()},
        contour_uncertainty_mm=settings.contour_uncertainty or 0.0,
        surface_rms_before_mm={str(l): v for l, v in s.rms_before.items()}, initial_load_scale=s.init_scale,
        iterations=sum(1 for h in opt.history if h["iteration"] > 0),
        forward_solves=problem.forward_solves, adjoint_solves=problem.adjoint_solves,
        sensitivity_solves=problem.sensitivity_solves, material=settings.model.material,
        # a nonlinear model's forward solves are Newton solves: their iterations, all told
        **({"newton_iterations": int(model.newton_iterations)} if model.nonlinear else {}),
        load_model=params.loads.kind, force_parameters=params.loads.n_params, force_scale_mN=params.force_scale,
        **load_summary(comm, params, x), stop_reason=plain(stop),
        converged=bool(opt.converged), solver_failure=bool(opt.solver_failure),
        physically_valid=folding["inverted_elements"] == 0, **folding,
        phases=[dict(phase=p, cycle=c, reason=r) for p, c, r in opt.reasons],
        solver_iterations=model.solver.iterations, solver=solver_summary(model.solver, model.solver_choice),
        time_s=time.perf_counter() - started, timing=s.timing,
        peak_rss_mb=comm.allreduce(peak_rss_mb()))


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
    then the estimated Poisson ratios), on every rank.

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
    Hi = np.linalg.pinv(H)
    sandwich = Hi @ (S.T @ S) @ Hi
    var = np.maximum(np.diag(sandwich), contour_uncertainty ** 2 * np.diag(Hi))[:p.n_E]
    return np.sqrt(np.maximum(var, 0.0)) * p.material_scale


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


def solver_summary(solver, choice=None):
    """Where the solver's time went: preconditioner set-ups (factorizations) against solves;
    choice: why this solver (ForwardModel.solver_choice)."""
    ksp = solver.ksp
    return dict(ksp=ksp.getType(), pc=ksp.getPC().getType(), choice=choice, setups=solver.rebuilds,
                setup_s=solver.setup_seconds, solves=solver.solves, solve_s=solver.seconds,
                iterations=solver.iterations)
