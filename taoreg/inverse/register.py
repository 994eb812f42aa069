"""Registration of a tetrahedral mesh to reference organ surfaces: the library call.

    min over E, F of  Phi = 1/2 sum_k sum_{v in S_k} w_v d_k(v + u_v)^2 (+ penalties),
    K(E) u = F,  E_min <= E <= E_max                                (the seed, Eqs. 4-5)

register_mesh() builds the problem (taoreg.inverse.setup.build: roles, distance maps, forward model, the data
terms of dataterms.DATA_TERMS and the load model of loads.LOAD_MODELS, parameters, initial
forces), optimizes it (Optimizer; with `undetermined` refit, again over the estimates the
data determine, the others held at E0: refit) and returns a Registration with its summary
(taoreg.inverse.summary).  It writes nothing: the checkpoints of the command line go
through on_phase_end.  Collective: the mesh and the reference surfaces are given on rank 0
(None on the other ranks).
"""
import sys
import time
from dataclasses import replace

import numpy as np

from ..errors import Alert, InputError, plain, printable
from ..labels import label_name
from ..parallel import on_root, print0, stage_end, world
from . import state as saved
from .determined import REFIT_ROUNDS, estimate_text, material_reasons
from .optimizer import Optimizer
from .result import Registration
from .rounds import checked, fit, galerkin_model
from .settings import RegistrationSettings
from .selection import fewer_walls, fitted_bic, levels_of_record, levels_record, reachable_bic
from .setup import build, carry_solves, release, setup_for
from .summary import E_uncertainty, map_folding, registration_summary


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
    log, lines = kept_log(comm, log)
    reference_surfaces = on_root(comm, chosen_surfaces, reference_surfaces, settings.organs)
    s = build(comm, settings, mesh, reference_surfaces, images, landmark_pairs, log)
    log_start(log, comm, s, settings.label_names)
    t = time.perf_counter()
    x = s.x0
    s, x, checked = resumed_walls(comm, settings, mesh, s, x, resume, log)
    start = resumed(comm, s, x, resume, log)
    opt = optimizer(s, settings, log, on_phase_end, start)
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
        stop = fit(opt, x, log)
        if s.full is not None and not opt.solver_failure and not checked:
            s, x, opt, stop = verified(comm, settings, mesh, s, x, opt, stop, log, on_phase_end)
        stop, opt = refit(comm, s, settings, x, opt, stop, log,
                          lambda: optimizer(s, settings, log, on_phase_end, None))
    opt.destroy()
    stage_end(s.timing, "optimization", t)
    res = finish(comm, s, opt, x, stop, mesh, settings, log, started)
    res.log_lines = lines
    return res


def resumed_walls(comm, settings, mesh, s, x, resume, log):
    """Collective: the Setup of the walls and modes a saved state was fitting with (its
    history's `loads`), and whether the selection's check by fitting is behind it (its
    `check`: "fitting" the check's fit, which the resumed run then keeps; "done"): (s, x,
    checked)."""
    last = resume.history[-1] if comm.rank == 0 and resume is not None and resume.history else {}
    levels, check = comm.bcast((last.get("loads"), last.get("check")) if comm.rank == 0 else None, root=0)
    if s.full is None or not levels:
        return s, x, False
    levels = levels_of_record(levels)
    if not any(row[0] == levels for row in s.load_choice.table):
        raise InputError(f"the checkpoint's loads {levels} are not a candidate of this run's load selection "
                         f"(`pressure_modes`, `boundary_modes` or `force_labels` differ)", collective=True)
    if levels != s.load_choice.levels:
        s2, x2 = setup_for(comm, settings, mesh, s, levels, x)
        release(s, x)
        s, x = s2, x2
        log(f"taoreg: {s.load_choice.describe(settings.label_names, 'resuming the walls of the checkpoint')}")
    s.params.load_check = check
    return s, x, check is not None


def verified(comm, settings, mesh, s, x, opt, stop, log, on_phase_end):
    """Collective: the load selection checked by fitting.  The screen linearizes E at E0, and a
    wall's load can stand in for a stiffness the fit has not reached; so the best candidate
    of fewer walls (selection.fewer_walls) is fitted too, from this fit's E, and the fit of
    the lesser BIC at its end (selection.fitted_bic) is kept.  The history's `check` says
    where this stands, and when the first fit is kept, a last checkpoint of it is written
    (the check's fit wrote its own).  Returns (s, x, opt, stop)."""
    levels = fewer_walls(s.load_choice)
    if levels is None:
        return s, x, opt, stop
    s2, x2 = setup_for(comm, settings, mesh, s, levels, x)
    s2.params.load_check = "fitting"
    log(f"taoreg: {s2.load_choice.describe(settings.label_names, 'fitting fewer walls to check the selection')}")
    opt2 = optimizer(s2, settings, log, on_phase_end, None, previous=opt)
    sigma, patches = settings.contour_uncertainty, s.load_choice.patches
    with checked(s.problem):  # the state at a fit's end: in the Galerkin basis already
        first = fitted_bic(s.problem, x, sigma, patches)

    def lost():
        # after a Galerkin round of the check: not even a further alternate_rtol off its misfit
        # would bring it below the first fit's BIC (which the rounds' test then ends)
        bound = reachable_bic(s2.problem, sigma, patches, settings.optimizer.alternate_rtol)
        return None if bound <= first else (f"the check's fit can no longer win: its BIC could reach {bound:.4g} "
                                            f"at best, against {first:.4g} with the screen's walls")

    stop2 = fit(opt2, x2, log, give_up=lost)
    with checked(s2.problem):
        bics = [first, fitted_bic(s2.problem, x2, sigma, patches)]
    keep = 1 if bics[1] <= bics[0] and not opt2.solver_failure else 0
    fits = tuple((dict(r.load_choice.levels), b) for r, b in zip((s, s2), bics))
    log(f"taoreg: fitted BIC {bics[0]:.4g} with the screen's walls, {bics[1]:.4g} with fewer: keeping "
        f"{'fewer' if keep else 'the screen' + chr(39) + 's'}")
    if keep:
        release(s, x)
        opt.destroy()
        s, x, opt, stop = s2, x2, opt2, stop2
    else:
        carry_solves(s2.problem, s.problem)
        release(s2, x2)
        opt2.destroy()
    s.params.load_check = "done"
    s.load_choice = replace(s.load_choice, fitted=fits)
    if opt.history:
        opt.history[-1].update(loads=levels_record(s.load_choice.levels), check="done")
        if not keep and on_phase_end is not None:
            last = opt.history[-1]
            on_phase_end(saved.capture(s.params, s.model, x, last["cycle"], last["phase"], None, opt, s.problem))
    return s, x, opt, stop


def optimizer(s, settings, log, on_phase_end, start=None, previous=None):
    """The Optimizer of the Setup s: checkpointing through on_phase_end, and going on from the
    saved state `start` (None: a fresh run), with the material entries a refit held then, or
    after an earlier optimizer `previous` (its history carried over)."""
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
    if previous is not None:
        opt.history, opt.reasons, opt.t0 = list(previous.history), list(previous.reasons), previous.t0
    return opt


def refit(comm, s, settings, x, opt, stop, log, new_optimizer):
    """Collective, with `undetermined` refit: while the finished fit leaves material entries
    undetermined (taoreg.inverse.determined) that are not held yet, at most REFIT_ROUNDS
    times, hold them at their initial value (E0, nu0) and restart the optimization from x
    over the rest (a new Optimizer: fresh TAO solves over the free entries, the history
    carried on).  Returns the last stop reason and Optimizer."""
    params, names = s.params, settings.label_names
    while settings.undetermined == "refit" and params.refits < REFIT_ROUNDS and not opt.solver_failure:
        with galerkin_model(s.problem):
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
        s.problem.forget()  # the points before the hold had the held entries free
        history, reasons, t0 = opt.history, opt.reasons, opt.t0
        opt.destroy()
        opt = new_optimizer()
        opt.history, opt.reasons, opt.t0 = history, reasons, t0
        stop = fit(opt, x, log)
    return stop, opt


def console_log(comm):
    """The default log of the library calls: rank 0 prints progress lines on stdout and
    Alerts (warnings, why a run stopped early or failed) on stderr, parameter marks removed
    and control characters (a newline or an ESC in a label name) escaped: one line each."""
    def log(text):
        print0(comm, printable(plain(text), None), file=sys.stderr if isinstance(text, Alert) else sys.stdout)

    return log


def kept_log(comm, log=None):
    """(log, lines): log (default console_log) that also keeps each line, as printed, in the
    list lines (the log of a result the library writes: taoreg.log); a log made here is
    returned as it is, with its lines."""
    if getattr(log, "lines", None) is not None:
        return log, log.lines
    shown = console_log(comm) if log is None else log
    lines = []

    def keep(text):
        lines.append(printable(plain(text), None))
        shown(text)

    keep.lines = lines
    return keep, lines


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
    if s.load_choice is not None:
        log(f"taoreg: {s.load_choice.describe(names)}")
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
    with checked(problem):
        phi = problem.objective(x)  # leaves the final state in problem.u (to galerkin.CHECK_RTOL)
    rms_after = s.misfit.rms()
    E = params.E(x)
    nu = params.nu(x)
    nu = model.poisson if nu is None else nu
    sigma = settings.contour_uncertainty or 0.0
    with galerkin_model(problem):  # within 6e-4 of the full model's (docs/performance.md)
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
