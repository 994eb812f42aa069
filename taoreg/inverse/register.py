"""Registration mode: wires the mesh, the reference surfaces, the model, the optimizer and the results."""
import os
import time
from dataclasses import dataclass, field, fields

import numpy as np

from .. import output
from ..errors import InputError
from ..fem import boundary
from ..fem.forward import ForwardModel
from ..fem.solver import DIRECT_MAX_TETS, LAG_MAX_ITS
from ..labels import region_values
from ..parallel import bcast_on_root, on_root, print0
from . import surfaces
from .distance import distance_map
from .initial import closest_point_field, initial_forces, rms_force
from .misfit import SurfaceMisfit
from .optimizer import Optimizer
from .parameters import ParameterSpace
from .problem import RegistrationProblem


def label_roles(mesh_labels, organs, fixed_labels, tissue_label, estimate_labels, force_labels, names):
    """Check which region plays which part; returns (tissue, estimate, force)."""
    labels = [int(l) for l in mesh_labels]
    name = lambda l: f"{l} ({names[l]})" if l in names else str(l)  # noqa: E731
    for l in organs:
        if l not in labels:
            raise InputError(f"organ label {name(l)} (-taoreg_reference_surfaces) is not a region of the mesh "
                            f"(regions: {', '.join(map(str, labels))})")
        if l in fixed_labels:
            raise InputError(f"label {name(l)} is both an organ and fixed (-taoreg_fixed_labels)")
    free = [l for l in labels if l not in fixed_labels]
    if tissue_label < 0:
        rest = [l for l in free if l not in organs]
        tissue = rest[0] if len(rest) == 1 else None
        if len(rest) > 1:
            tissue = -1  # chosen by volume by the caller
    else:
        if tissue_label not in labels:
            raise InputError(f"-taoreg_tissue_label {tissue_label} is not a region of the mesh")
        if tissue_label in fixed_labels:
            raise InputError(f"-taoreg_tissue_label {tissue_label} is fixed; the tissue must deform")
        tissue = tissue_label
    estimate = list(organs) if estimate_labels is None else list(estimate_labels)
    for l in estimate:
        if l not in labels:
            raise InputError(f"-taoreg_estimate_labels: {l} is not a region of the mesh")
        if l in fixed_labels:
            raise InputError(f"-taoreg_estimate_labels: {name(l)} is fixed; its E has no effect")
    if tissue is not None and tissue in estimate:
        raise InputError(f"-taoreg_estimate_labels includes the tissue label {name(tissue)}, whose E "
                        f"fixes the scale; choose another -taoreg_tissue_label or estimate fewer")
    if all(l in estimate for l in free):
        raise InputError("the scale of E and F is not determined: (cE, cF) gives the same displacement, "
                        "so at least one region must keep its E0; remove one from -taoreg_estimate_labels "
                        "or set -taoreg_tissue_label")
    force = list(organs) if force_labels is None else list(force_labels)
    for l in force:
        if l not in labels:
            raise InputError(f"-taoreg_force_labels: {l} is not a region of the mesh")
    if not force:
        raise InputError("-taoreg_force_labels is empty: without forces nothing deforms")
    return tissue, sorted(estimate), sorted(force)


def largest_region(mesh, candidates):
    from ..mesh.tetmesh import signed_volumes

    vol = signed_volumes(mesh.points, mesh.tets)
    return max(candidates, key=lambda l: vol[mesh.regions == l].sum())


@dataclass
class Config:
    """The settings of a registration (the -taoreg_ options of registration mode)."""

    fixed_labels: tuple = ()
    fix_outer_boundary: bool = False
    tissue_label: int = -1
    estimate_labels: tuple = None
    force_labels: tuple = None
    E0: dict = field(default_factory=lambda: {None: 10.0})
    E_min: dict = field(default_factory=lambda: {None: 0.1})
    E_max: dict = field(default_factory=lambda: {None: 1e4})
    poisson: dict = field(default_factory=lambda: {None: 0.45})
    weights: str = "unit"
    distance_spacing: float = 1.0
    distance_margin: float = 10.0
    init: str = "distance"
    gradient: str = "adjoint"
    alternate: bool = True
    alternate_its: int = 5
    alternate_cycles: int = 20
    alternate_rtol: float = 1e-3
    rms_tol: float = 1e-3
    force_penalty: float = 0.0
    energy_penalty: float = 0.0
    init_smoothing: int = 5
    force_scale: float = 0.0
    partition: str = "petsc"
    direct_max_tets: int = DIRECT_MAX_TETS
    E_gauss_newton: bool = True
    lag_pc: bool = True
    lag_max_its: int = LAG_MAX_ITS
    restart: str = None
    output: str = "out"
    label_names: dict = field(default_factory=dict)
    quiet: bool = False

    @classmethod
    def from_options(cls, opts):
        cfg = cls(**{f.name: opts[f.name] for f in fields(cls)})
        cfg.check()
        return cfg

    def check(self):
        if self.distance_spacing <= 0 or self.distance_margin < 0:
            raise InputError("-taoreg_distance_spacing must be > 0 and -taoreg_distance_margin >= 0",
                             collective=True)
        if self.alternate_its < 1 or self.alternate_cycles < 1:
            raise InputError("-taoreg_alternate_its and -taoreg_alternate_cycles must be at least 1",
                             collective=True)
        if self.lag_max_its < 1:
            raise InputError("-taoreg_lag_max_its must be at least 1", collective=True)
        if min(self.force_penalty, self.energy_penalty, self.force_scale, self.init_smoothing) < 0:
            raise InputError("-taoreg_force_penalty, -taoreg_energy_penalty, -taoreg_force_scale and "
                             "-taoreg_init_smoothing must be >= 0", collective=True)


@dataclass
class Setup:
    """Everything a registration needs, made by build()."""

    model: object
    misfit: object
    params: object
    problem: object
    roles: dict
    maps: dict
    x0: object
    rms_before: dict
    timing: dict


def build(comm, cfg, mesh, reference):
    """Collective.  mesh: TetMesh (rank 0); reference: {label: Surface} (rank 0)."""
    timing = {}

    def prepare():
        organs = sorted(reference)
        tissue, estimate, force = label_roles(mesh.labels, organs, cfg.fixed_labels, cfg.tissue_label,
                                              cfg.estimate_labels, cfg.force_labels, cfg.label_names)
        if tissue == -1:
            tissue = largest_region(mesh, [l for l in mesh.labels if l not in organs and l not in cfg.fixed_labels])
        fixed = boundary.fixed_nodes(mesh, cfg.fixed_labels, cfg.fix_outer_boundary)
        organ_nodes = {l: surfaces.organ_surface_nodes(mesh, l, cfg.weights) for l in organs}
        force_mask = np.zeros(len(mesh.points), dtype=bool)
        for l in force:
            force_mask[organ_nodes[l][0] if l in organ_nodes else surfaces.organ_surface_nodes(mesh, l)[0]] = True
        # A passive organ (matched, but not in the force labels) takes no force anywhere on its
        # surface, also where it touches a force-bearing organ.
        for l in organs:
            if l not in force:
                force_mask[organ_nodes[l][0]] = False
        force_mask &= ~fixed
        if not force_mask.any():
            raise InputError("no force node: every surface node of -taoreg_force_labels is fixed")
        return dict(organs=organs, tissue=None if tissue is None else int(tissue), estimate=estimate,
                    force=force, fixed=fixed, organ_nodes=organ_nodes, force_mask=force_mask)

    roles = on_root(comm, prepare)
    t = time.perf_counter()
    maps = bcast_on_root(comm, lambda: {l: distance_map(s.vertices, s.triangles, cfg.distance_spacing,
                                                        cfg.distance_margin) for l, s in reference.items()})
    timing["distance_maps_s"] = time.perf_counter() - t

    t = time.perf_counter()
    need_F0 = cfg.init == "distance" or not cfg.force_scale  # F0 also gives the force unit
    prescribed = on_root(comm, lambda: closest_point_field(mesh, roles["organ_nodes"], maps, cfg.init_smoothing)
                         if need_F0 else None)
    model = ForwardModel(comm, mesh, roles["fixed"] if comm.rank == 0 else None, cfg.poisson, cfg.partition,
                         cfg.direct_max_tets)
    lm = model.lm
    labels = model.labels

    def to_new():
        inv = np.empty(len(mesh.points), dtype=np.int64)
        inv[lm.new2old] = np.arange(len(mesh.points))
        organ_nodes = {l: (inv[n], w) for l, (n, w) in roles["organ_nodes"].items()}
        return dict(roles, organ_nodes=organ_nodes, force_mask=lm.to_new(roles["force_mask"]), fixed=None)

    roles = bcast_on_root(comm, to_new)
    E0 = region_values(labels, cfg.E0, "E0", 0.0)
    E_min = region_values(labels, cfg.E_min, "E_min", 0.0)
    E_max = region_values(labels, cfg.E_max, "E_max", 0.0)
    for l, lo, e, hi in zip(labels, E_min, E0, E_max):
        if l in roles["estimate"] and not lo <= e <= hi:
            raise InputError(f"E0 {e:g} of label {l} is outside its bounds [-taoreg_E_min {lo:g}, "
                             f"-taoreg_E_max {hi:g}]", collective=True)
    misfit = SurfaceMisfit(lm, roles["organ_nodes"], maps)
    force_nodes = np.flatnonzero(roles["force_mask"])
    params = ParameterSpace(lm, labels, E0, roles["estimate"], E_min, E_max, force_nodes)
    F0 = None
    if need_F0:
        d = model.scatter_nodal(prescribed)
        F0, u0 = initial_forces(model, params, E0, roles["force_mask"], d)
        d.destroy()
        u0.destroy()
    params.force_scale = cfg.force_scale or rms_force(comm, F0, params.n_force_nodes) or 1.0
    problem = RegistrationProblem(model, misfit, params, cfg.force_penalty, cfg.gradient,
                                  energy_penalty=cfg.energy_penalty)
    x0 = params.initial(F0 if cfg.init == "distance" else None)
    zero = model.vec()
    misfit(zero)
    zero.destroy()
    rms_before = misfit.rms()
    timing["setup_s"] = time.perf_counter() - t
    return Setup(model, misfit, params, problem, roles, maps, x0, rms_before, timing)


@dataclass
class Result:
    """A finished registration; U, F, E_cells and summary['time_s'] are on rank 0 only."""

    summary: dict
    U: np.ndarray
    F: np.ndarray
    E: np.ndarray
    E_cells: np.ndarray
    optimizer: object
    setup: Setup
    x: object


def register(comm, cfg, mesh, reference, log=None):
    """Collective: build the problem, optimize, gather the results.  mesh, reference: on rank 0."""
    t0 = time.perf_counter()
    log = log or ((lambda s: None) if cfg.quiet else (lambda s: print0(comm, s)))
    names = cfg.label_names
    name = lambda l: names.get(int(l), str(int(l)))  # noqa: E731

    s = build(comm, cfg, mesh, reference)
    model, misfit, params, problem, roles = s.model, s.misfit, s.params, s.problem, s.roles
    lm, labels, x = model.lm, model.labels, s.x0
    log(f"taoreg: {lm.n_nodes} nodes, {lm.n_elements} tetrahedra on {comm.size} rank(s); organs "
        f"{', '.join(name(l) for l in roles['organs'])}; tissue "
        f"{name(roles['tissue']) if roles['tissue'] is not None else '-'}; estimating E of "
        f"{', '.join(name(l) for l in roles['estimate']) or 'none'}; {params.n_force_nodes} force nodes "
        f"({3 * params.n_force_nodes} force parameters, unit {params.force_scale:.3g} mN)")
    log("taoreg: RMS surface distance before registration: " +
        ", ".join(f"{name(l)} {v:.3f} mm" for l, v in s.rms_before.items()))

    t = time.perf_counter()
    from ..app import checkpoint

    if comm.rank == 0:
        output.make_folder(cfg.output)
    path = os.path.join(cfg.output, "checkpoint.h5")
    n_tets = lm.n_elements

    def save(xx, cycle, phase, start):
        checkpoint.write(path, params, model, xx, cycle, phase, start, opt, problem, n_tets)

    resume, state = None, None
    if cfg.restart:
        state = on_root(comm, checkpoint.read, cfg.restart)
        force_file = lm.new2old[np.flatnonzero(roles["force_mask"])] if comm.rank == 0 else None
        checkpoint.restore(state, params, model, x, lm.n_nodes, n_tets, force_file, cfg.restart)
        state = comm.bcast(state, root=0)
        resume = (int(state["cycle"]), str(state["phase"]), float(state["cycle_start_objective"]))
        log(f"taoreg: resuming {cfg.restart} after the {resume[1]} phase of cycle {resume[0]}")
    opt = Optimizer(problem, log=log, alternate=cfg.alternate, phase_its=cfg.alternate_its,
                    max_cycles=cfg.alternate_cycles, cycle_rtol=cfg.alternate_rtol, rms_tol=cfg.rms_tol,
                    label_names=names, lag_pc=cfg.lag_pc,
                    lag_max_its=cfg.lag_max_its, on_phase_end=save, resume=resume,
                    gauss_newton_E=cfg.E_gauss_newton)
    if state is not None:
        opt.history, opt.reasons = list(state["history"]), list(state["reasons"])
        problem.forward_solves = int(state["forward_solves"])
        problem.adjoint_solves = int(state["adjoint_solves"])
    stop = opt.run(x)
    opt.destroy()
    s.timing["optimization_s"] = time.perf_counter() - t
    phi = problem.objective(x)  # leaves the final state in problem.u
    rms_after = misfit.rms()
    E = params.E(x)
    log(f"taoreg: stopped: {stop}")
    log(f"taoreg: objective {phi:.6g} mm^2; RMS surface distance " +
        ", ".join(f"{name(l)} {v:.4f} mm" for l, v in rms_after.items()) + "; E " +
        ", ".join(f"{name(labels[r])} {E[r]:.4g} kPa" for r in params.est))

    U = model.gather_nodal(problem.u)
    Fv = model.vec()
    params.force_vector(x, Fv)
    F = model.gather_nodal(Fv)
    Fv.destroy()
    E_cells = model.gather_cells(E[np.searchsorted(labels, lm.regions)])
    summary = dict(
        mode="register", mesh=mesh.source if comm.rank == 0 else None, ranks=comm.size,
        E={str(int(l)): float(e) for l, e in zip(labels, E)},
        estimated=[int(l) for l in roles["estimate"]], tissue_label=roles["tissue"],
        objective=phi, surface_rms_mm={str(l): v for l, v in rms_after.items()},
        surface_rms_before_mm={str(l): v for l, v in s.rms_before.items()},
        iterations=sum(1 for h in opt.history if h["iteration"] > 0),
        forward_solves=problem.forward_solves, adjoint_solves=problem.adjoint_solves,
        sensitivity_solves=problem.sensitivity_solves,
        force_parameters=3 * params.n_force_nodes, force_scale_mN=params.force_scale, stop_reason=stop,
        converged=bool(opt.converged), solver_failure=bool(opt.solver_failure),
        phases=[dict(phase=p, cycle=c, reason=r) for p, c, r in opt.reasons],
        solver_iterations=model.solver.iterations, solver=_solver_summary(model.solver),
        time_s=time.perf_counter() - t0, timing=s.timing,
        peak_rss_mb=comm.allreduce(_peak_rss_mb()))
    return Result(summary, U, F, E, E_cells, opt, s, x)


def _solver_summary(solver):
    """Where the solver's time went: preconditioner set-ups (factorizations) against solves."""
    ksp = solver.ksp
    return dict(ksp=ksp.getType(), pc=ksp.getPC().getType(), setups=solver.rebuilds,
                setup_s=solver.setup_seconds, solves=solver.solves, solve_s=solver.seconds,
                iterations=solver.iterations)


def _peak_rss_mb():
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run_register(comm, opts, mesh, reference):
    """Registration mode of the command line on a mesh and reference surfaces (rank 0)."""
    t0 = time.perf_counter()
    cfg = Config.from_options(opts)
    opts.check_used()
    res = register(comm, cfg, mesh, reference)
    if comm.rank == 0:
        t = time.perf_counter()
        with output.Staging(cfg.output) as st:
            write_results(st, mesh, res)
            res.summary["timing"]["output_s"] = time.perf_counter() - t
            res.summary["time_s"] = time.perf_counter() - t0
            output.write_json(st.path("summary.json"), res.summary)
        if not cfg.quiet:
            print(f"taoreg: wrote {os.path.join(cfg.output, 'result.h5')}, result.xdmf and summary.json "
                  f"in {time.perf_counter() - t0:.1f} s", flush=True)
    comm.Barrier()
    return res


def write_results(staging, mesh, res):
    """result.h5 and result.xdmf into a staging folder (rank 0)."""
    labels = res.setup.model.labels
    output.write_result(
        staging.path("result.h5"), staging.path("result.xdmf"), mesh.points, mesh.tets,
        point_data={"displacement": res.U, "force": res.F},
        cell_data={"region": mesh.regions, "E": res.E_cells},
        groups={"parameters": {"labels": np.asarray(labels), "E": res.E,
                               "estimated": np.asarray(res.setup.roles["estimate"])},
                "history": res.optimizer.history_arrays()},
        attrs={"objective": res.summary["objective"], "stop_reason": res.summary["stop_reason"]})
