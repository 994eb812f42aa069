"""Registration of a tetrahedral mesh to reference organ surfaces: the library call.

    min over E, F of  Phi = 1/2 sum_k sum_{v in S_k} w_v d_k(v + u_v)^2 (+ penalties),
    K(E) u = F,  E_min <= E <= E_max                                (the seed, Eqs. 4-5)

register_mesh() builds the problem (build: roles, distance maps, forward model, the data
terms of dataterms.DATA_TERMS and the load model of loads.LOAD_MODELS, parameters, initial
forces), optimizes it (Optimizer; with `undetermined` refit, again over the estimates the
data determine, the others held at E0: refit) and returns a Registration with its summary
(taoreg.inverse.summary).  It writes nothing: the checkpoints of the command line go
through on_phase_end.  Collective: the mesh and the reference surfaces are given on rank 0
(None on the other ranks).
"""
import sys
import time
from dataclasses import dataclass

import numpy as np

from ..errors import Alert, InputError, plain, printable
from ..fem import boundary
from ..fem.model import make_model
from ..labels import label_name, region_values
from ..mesh.tetmesh import signed_volumes
from ..parallel import bcast_on_root, on_root, print0, world
from . import state as saved
from . import surfaces
from .determined import REFIT_ROUNDS, estimate_text, material_reasons
from .distance import distance_map
from .initial import best_scale, closest_point_field, initial_forces, rms_force
from .loads import LOAD_MODELS
from .dataterms import DATA_TERMS
from .misfit import DataMisfit, SurfaceMisfit
from .optimizer import Optimizer
from .parameters import ParameterSpace
from .problem import RegistrationProblem
from .result import Registration
from .roles import label_roles
from .settings import RegistrationSettings
from .summary import E_uncertainty, map_folding, registration_summary


@dataclass
class Setup:
    """Everything a registration needs, made by build().

    roles: the Roles of the regions; organ_nodes {label: (nodes, weights)} and force_mask
    (bool per node) in the distributed numbering, on every rank; maps: {label: DistanceMap};
    x0: the initial parameters; rms_before: {label: RMS surface distance (mm)} at u = 0;
    init_scale: the factor of the initial loads (taoreg.inverse.initial.best_scale).
    """

    model: object
    misfit: object
    params: object
    problem: object
    roles: object
    organ_nodes: dict
    force_mask: np.ndarray
    maps: dict
    x0: object
    rms_before: dict
    timing: dict
    init_scale: float = 1.0
    rms_before_total: float = float("inf")


def build(comm, settings, mesh, reference_surfaces, images=None, pairs=None, log=print):
    """Collective.  mesh: TetMesh (rank 0); reference_surfaces: {label: Surface} (rank 0),
    one per organ; images: ImageData for an image term, pairs: (moving, reference) points
    (k, 3) for a landmark-pair term (rank 0; None: no such term)."""
    timing = {}
    roles, nodes = on_root(comm, surface_roles, mesh, reference_surfaces, settings) or (None, None)
    roles = comm.bcast(roles, root=0)
    t = time.perf_counter()
    maps = bcast_on_root(comm, lambda: {l: distance_map(s.vertices, s.triangles, settings.distance_spacing,
                                                        settings.distance_margin)
                                        for l, s in reference_surfaces.items()})
    timing["distance_maps_s"] = time.perf_counter() - t

    t = time.perf_counter()
    need_F0 = settings.init == "distance" or not settings.force_scale  # F0 also gives the force unit
    prescribed = on_root(comm, lambda: closest_point_field(mesh, nodes["organ_nodes"], maps, settings.init_smoothing)
                         if need_F0 else None)
    m = settings.model
    if m.material != "linear" and settings.energy_penalty:
        raise InputError("`energy_penalty` needs the linear material (it is u^T K u / 2)", collective=True)
    model = make_model(comm, mesh, nodes["fixed"] if comm.rank == 0 else None, m, variable_poisson=roles.poisson)
    organ_nodes, force_mask = bcast_on_root(comm, distributed_nodes, nodes, model.lm)
    E0, E_min, E_max = moduli(model.labels, settings, roles.estimate)
    misfit = DataMisfit(SurfaceMisfit(model.lm, organ_nodes, maps),
                        data_terms(comm, settings, mesh, model, roles, dict(images=images, landmark_pairs=pairs),
                                   nodes, log))
    loads = LOAD_MODELS[settings.loads](comm, settings, mesh, roles, nodes, model.lm, force_mask)
    params = ParameterSpace(model.lm, model.labels, E0, roles.estimate, E_min, E_max, loads, nu0=model.poisson,
                            estimate_nu=roles.poisson, nu_min=settings.poisson_min, nu_max=settings.poisson_max)
    F0 = None
    if need_F0:
        d = model.scatter_nodal(prescribed)
        F0, u0 = initial_forces(model, params, E0, force_mask, d)
        d.destroy()
        u0.destroy()
    params.force_scale = settings.force_scale or rms_force(comm, F0, loads.n_params) or 1.0
    problem = RegistrationProblem(model, misfit, params, settings.force_penalty, settings.gradient,
                                  energy_penalty=settings.energy_penalty)
    x0 = params.initial(F0 if settings.init == "distance" else None)
    init_scale = best_scale(problem, x0) if settings.init == "distance" else 0.0
    zero = model.vec()
    misfit(zero)
    zero.destroy()
    rms_before, rms_before_total = misfit.rms(), misfit.total_rms()
    timing["setup_s"] = time.perf_counter() - t
    return Setup(model, misfit, params, problem, roles, organ_nodes, force_mask, maps, x0, rms_before, timing,
                 init_scale, rms_before_total)


def data_terms(comm, settings, mesh, model, roles, data, nodes, log):
    """Collective: the data terms (dataterms.DATA_TERMS) whose inputs are given, data: {its
    keyword: its input} (rank 0; nodes: surface_roles' on rank 0)."""
    given = comm.bcast([k for k in DATA_TERMS if data[k] is not None] if comm.rank == 0 else None, root=0)
    return [DATA_TERMS[k](comm, settings, mesh, model.lm, roles, nodes, data[k], log) for k in given]


def surface_roles(mesh, reference_surfaces, settings):
    """Rank 0: the Roles of the regions, and in file order the fixed nodes, the organs'
    surface nodes with their weights and the force nodes; the reference surfaces checked
    against the mesh first (surfaces.check_placement: in mm, in its frame)."""
    m = settings.model
    settings.check_regions(mesh.labels, mesh.source)  # a per-label setting naming no region would be ignored
    organs = sorted(reference_surfaces)
    surfaces.check_placement(mesh, reference_surfaces, settings.label_names)
    volume = signed_volumes(mesh.points, mesh.tets)
    sizes = {int(l): float(volume[mesh.regions == l].sum()) for l in mesh.labels}
    roles = label_roles(sizes, organs, m.fixed_labels, settings.tissue_label, settings.estimate_labels,
                        settings.force_labels, settings.label_names, settings.estimate_poisson)
    fixed = boundary.fixed_nodes(mesh, m.fixed_labels, m.fix_outer_boundary)
    organ_nodes = {l: surfaces.organ_surface_nodes(mesh, l, settings.weights) for l in organs}
    force_mask = np.zeros(len(mesh.points), dtype=bool)
    for l in roles.force:
        force_mask[organ_nodes[l][0] if l in organ_nodes else surfaces.organ_surface_nodes(mesh, l)[0]] = True
    # A passive organ (matched, but not in the force labels) takes no force anywhere on its
    # surface, also where it touches a force-bearing organ.
    for l in organs:
        if l not in roles.force:
            force_mask[organ_nodes[l][0]] = False
    force_mask &= ~fixed
    if not force_mask.any():
        raise InputError("no force node: every surface node of `force_labels` is fixed")
    return roles, dict(fixed=fixed, organ_nodes=organ_nodes, force_mask=force_mask)


def distributed_nodes(nodes, lm):
    """Rank 0: the organs' surface nodes and the force mask in the distributed numbering."""
    inv = lm.new_of_old()
    organ_nodes = {l: (inv[n], w) for l, (n, w) in nodes["organ_nodes"].items()}
    return organ_nodes, lm.to_new(nodes["force_mask"])


def moduli(labels, settings, estimate):
    """E0, E_min and E_max per label, checked: positive, and E0 within the bounds where estimated."""
    E0 = region_values(labels, settings.model.E0, "E0", 0.0)
    E_min = region_values(labels, settings.E_min, "E_min", 0.0)
    E_max = region_values(labels, settings.E_max, "E_max", 0.0)
    for l, lo, e, hi in zip(labels, E_min, E0, E_max):
        if l in estimate and not lo <= e <= hi:
            raise InputError(f"E0 {e:g} of label {l} is outside its bounds [`E_min` {lo:g}, `E_max` {hi:g}]",
                             collective=True)
    return E0, E_min, E_max


def register_mesh(mesh, reference_surfaces, settings=None, *, comm=None, log=None, on_phase_end=None,
                  resume=None, images=None, landmark_pairs=None, **changes):
    """Register a tetrahedral mesh of the moving anatomy to reference organ surfaces.

    Collective.  mesh: TetMesh (rank 0, None elsewhere); reference_surfaces: {label: Surface}
    of the organs (rank 0); settings: RegistrationSettings, with `changes` applied by name
    (e.g. fixed_labels=(5,), alternate_cycles=10).  log(text): the progress lines, and as
    taoreg.errors.Alert the warnings and why the run stopped early or failed (default:
    console_log, rank 0 prints them); on_phase_end(state): called on every rank after each
    phase with a RegistrationState on rank 0 (None elsewhere), e.g. to checkpoint; resume: a
    RegistrationState (rank 0) to go on from.  images: taoreg.inverse.dataterms.ImageData
    (rank 0), for an image term in Phi; landmark_pairs: (moving, reference) points (k, 3) (rank
    0), for a landmark-pair term.  Writes nothing; returns a Registration.
    """
    started = time.perf_counter()
    settings = (settings or RegistrationSettings()).replace(**changes)
    comm = world() if comm is None else comm
    log = console_log(comm) if log is None else log
    reference_surfaces = on_root(comm, chosen_surfaces, reference_surfaces, settings.organs)
    s = build(comm, settings, mesh, reference_surfaces, images, landmark_pairs, log)
    log_start(log, comm, s, settings.label_names)
    t = time.perf_counter()
    x = s.x0
    start = resumed(comm, s, x, resume, log)
    new_optimizer = lambda start=None: optimizer(s, settings, log, on_phase_end, start)  # noqa: E731
    opt = new_optimizer(start)
    sigma, before = settings.contour_uncertainty or 0.0, s.rms_before_total
    if start is None and before <= sigma:
        # the discrepancy principle before any fit: what is left is within the contours' own
        # uncertainty, so no load is told by the data (identical images would otherwise fit
        # the meshing's staircase and drive E to a bound)
        x.getArray()[s.params.n_E_local:] = 0.0
        opt.converged = True
        opt.stop_reason = stop = (f"nothing to register: the surfaces already match within the contour "
                                  f"uncertainty (RMS {before:.3g} mm <= `contour_uncertainty` {sigma:.3g} mm); "
                                  f"no loads, E as given")
        log(f"taoreg: {stop}")
    else:
        stop = opt.run(x)
        stop, opt = refit(comm, s, settings, x, opt, stop, log, new_optimizer)
    opt.destroy()
    s.timing["optimization_s"] = time.perf_counter() - t
    return finish(comm, s, opt, x, stop, mesh, settings, log, started)


def optimizer(s, settings, log, on_phase_end, start=None):
    """The Optimizer of the Setup s: checkpointing through on_phase_end, and going on from the
    saved state `start` (None: a fresh run), with the material entries a refit held then."""
    if start is not None and start.history and start.history[-1].get("held"):
        last = start.history[-1]
        s.params.hold({int(k): why for k, why in last["held"]}, s.x0)
        s.params.refits = int(last.get("refit", 1))
    opt = Optimizer(s.problem, settings.optimizer, log=log, names=settings.label_names,
                    resume=None if start is None else (start.cycle, start.phase, start.cycle_start_objective),
                    contour_uncertainty=settings.contour_uncertainty or 0.0)
    if on_phase_end is not None:
        opt.on_phase_end = lambda xx, cycle, phase, cycle_start: on_phase_end(
            saved.capture(s.params, s.model, xx, cycle, phase, cycle_start, opt, s.problem))
    if start is not None:
        opt.history, opt.reasons = list(start.history), list(start.reasons)
        s.problem.forward_solves, s.problem.adjoint_solves = start.forward_solves, start.adjoint_solves
    return opt


def refit(comm, s, settings, x, opt, stop, log, new_optimizer):
    """Collective, with `undetermined` refit: while the finished fit leaves material entries
    undetermined (taoreg.inverse.determined) that are not held yet, at most REFIT_ROUNDS
    times, hold them at their initial value (E0, nu0) and restart the optimization from x
    over the rest (a new Optimizer: fresh TAO solves over the free entries, the history
    carried on).  Returns the last stop reason and Optimizer."""
    params, names = s.params, settings.label_names
    while settings.undetermined == "refit" and params.refits < REFIT_ROUNDS and not opt.solver_failure:
        sd = E_uncertainty(comm, s.problem, x, settings.contour_uncertainty or 0.0)
        nu = params.nu(x)
        why = material_reasons(params, params.E(x), nu, sd)
        new = {k: w for k, w in enumerate(why) if w is not None and k not in params.held}
        if not new:
            break
        params.refits += 1
        left = [f"{kind} {label_name(params.labels[r], names)} ({new[k]})"
                for k, (r, kind) in enumerate(params.materials) if k in new]
        log(f"taoreg: refit {params.refits}: left out as not determined by these data, held at its initial "
            f"value (E0: the least informative assumption): {', '.join(left)}; restarting the fit over the "
            f"remaining parameters")
        params.hold(new, x)
        history, reasons, t0 = opt.history, opt.reasons, opt.t0
        opt.destroy()
        opt = new_optimizer()
        opt.history, opt.reasons, opt.t0 = history, reasons, t0
        stop = opt.run(x)
    return stop, opt


def console_log(comm):
    """The default log of the library calls: rank 0 prints progress lines on stdout and
    Alerts (warnings, why a run stopped early or failed) on stderr, parameter marks removed
    and control characters (a newline or an ESC in a label name) escaped: one line each."""
    def log(text):
        print0(comm, printable(plain(text), None), file=sys.stderr if isinstance(text, Alert) else sys.stdout)

    return log


def chosen_surfaces(reference_surfaces, organs):
    """Rank 0: the surfaces of the chosen organs (all when organs is None), by label."""
    reference_surfaces = {int(l): s for l, s in reference_surfaces.items()}
    if organs is None:
        return reference_surfaces
    missing = sorted(set(organs) - set(reference_surfaces))
    if missing:
        raise InputError(f"`reference_surfaces` has no surface for organ(s) {missing}")
    return {l: reference_surfaces[l] for l in sorted(organs)}


def log_start(log, comm, s, names):
    roles, params, lm = s.roles, s.params, s.model.lm
    name = lambda l: label_name(l, names)  # noqa: E731
    log(f"taoreg: {lm.n_nodes} nodes, {lm.n_elements} tetrahedra on {comm.size} rank(s); organs "
        f"{', '.join(name(l) for l in roles.organs)}; tissue "
        f"{name(roles.tissue) if roles.tissue is not None else '-'}; estimating E of "
        f"{', '.join(name(l) for l in roles.estimate) or 'none'}"
        f"{'; Poisson ratio of ' + ', '.join(name(l) for l in roles.poisson) if roles.poisson else ''}; "
        f"{params.loads.describe(names)}, "
        f"unit {params.force_scale:.3g} {params.loads.unit}); solver {s.model.solver_choice}")
    log("taoreg: RMS surface distance before registration: " +
        ", ".join(f"{name(l)} {v:.3f} mm" for l, v in s.rms_before.items()) +
        f"; initial loads scaled by {s.init_scale:.2f}")


def resumed(comm, s, x, resume, log):
    """Collective: put a saved state (rank 0) into x; returns it on every rank (None: a fresh run)."""
    if comm.bcast(resume is not None if comm.rank == 0 else None, root=0) is False:
        return None
    lm = s.model.lm
    loads = s.params.loads
    force_nodes = None  # of loads given per node, as indices of the mesh as read
    if loads.per_node:
        nodes = np.concatenate(comm.allgather(loads.force_local + lm.lo))
        force_nodes = lm.new2old[nodes] if comm.rank == 0 else None
    state = saved.restore(comm, resume, s.params, s.model, x, force_nodes)
    log(f"taoreg: resuming {state.source} after the {state.phase} phase of cycle {state.cycle}")
    return state


def finish(comm, s, opt, x, stop, mesh, settings, log, started):
    """Collective: the final state, its log lines, and the Registration with its summary."""
    model, params, problem = s.model, s.params, s.problem
    lm, labels = model.lm, model.labels
    phi = problem.objective(x)  # leaves the final state in problem.u
    rms_after = s.misfit.rms()
    E = params.E(x)
    nu = params.nu(x)
    nu = model.poisson if nu is None else nu
    sigma = settings.contour_uncertainty or 0.0
    sd = E_uncertainty(comm, problem, x, sigma)
    why = material_reasons(params, E, nu, sd)  # None: determined by the data
    why = [params.held.get(k, w) for k, w in enumerate(why)]
    E_sd, nu_sd = sd[:len(params.est)], sd[len(params.est):]
    U = model.gather_nodal(problem.u)
    folding = comm.bcast(map_folding(mesh, U) if comm.rank == 0 else None, root=0)
    if folding["inverted_elements"]:
        stop = (f"{stop}; but the map inverts {folding['inverted_elements']} elements (det(I + grad u) down to "
                f"{folding['min_jacobian']:.3g}): the result is not physically valid")
    # a run whose solver failed or whose map folds elements (exit status 3 or 4 on the
    # command line): an Alert, said even in a quiet run; the end of the cycles a run was given
    # is not a failure
    failed = opt.solver_failure or folding["inverted_elements"]
    log(Alert(f"taoreg: stopped: {stop}") if failed else f"taoreg: stopped: {stop}")
    log_end(log, params, labels, settings.label_names, phi, rms_after, sigma, E, nu, sd, why)
    if folding["inverted_elements"]:
        log(Alert(f"taoreg: WARNING: {folding['inverted_elements']} elements of the map are inverted: the result "
                  f"is not physically valid (try smoother loads, `loads` pressure)"))
    Fv = model.vec()
    params.force_vector(x, Fv)
    F = model.gather_nodal(Fv)
    Fv.destroy()
    E_cells = model.gather_cells(E[np.searchsorted(labels, lm.regions)])
    summary = registration_summary(comm, s, opt, x, mesh, settings, started, phi=phi, rms_after=rms_after, E=E,
                                   E_sd=E_sd, nu=nu, nu_sd=nu_sd, folding=folding, stop=stop, why=why)
    return Registration(mesh=mesh, E={int(l): float(e) for l, e in zip(labels, E)},
                        estimated=tuple(int(l) for l in s.roles.estimate), displacement=U, forces=F,
                        E_cells=E_cells, history=opt.history, summary=summary, stop_reason=stop, comm=comm,
                        started=started, E_sd={int(labels[r]): float(E_sd[k]) for k, r in enumerate(params.est)},
                        label_names=dict(settings.label_names))


def log_end(log, params, labels, names, phi, rms_after, sigma, E, nu, sd, why):
    """The log line of the final objective, surface distances and material parameters: each
    estimate with its sd, or why the data do not determine it (why: per material entry,
    None when determined; taoreg.inverse.determined), and the value a refit held it at."""
    name = lambda l: label_name(l, names)  # noqa: E731

    def text(k):
        r, kind = params.materials[k]
        value = E[r] if kind == "E" else nu[r]
        return estimate_text(name(labels[r]), value, sd[k], why[k], kind, value if k in params.held else None)

    k_E = range(len(params.est))
    log(f"taoreg: objective {phi:.6g} mm^2; RMS surface distance " +
        ", ".join(f"{name(l)} {v:.4f} mm" for l, v in rms_after.items()) +
        (f" (contour uncertainty {sigma:.3g} mm)" if sigma else "") + "; E " +
        ", ".join(text(k) for k in k_E) +
        "".join(f"; nu {text(k)}" for k in range(len(params.est), params.n_E)))
