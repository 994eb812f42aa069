"""The set-up of a registration: roles, distance maps, the forward model, the data terms, the
load model and its parameters, and the initial guess (build), with the load selection
(taoreg.inverse.selection): the screen that chooses the walls and modes of a pressure model
from the data at the initial guess (select_walls), and the set-up of another of its
candidates from a fit (setup_for, transfer, release), which the check by fitting
(taoreg.inverse.register.verified) and a resumed run use.  Collective: the mesh and the
reference surfaces on rank 0 (None on the other ranks).
"""
import time
from dataclasses import dataclass, replace

import numpy as np

from ..errors import InputError
from ..fem import boundary
from ..fem.model import make_model
from ..labels import region_values
from ..mesh.tetmesh import signed_volumes
from ..parallel import bcast_on_root, on_root, shared, stage_end
from . import surfaces
from .dataterms import DATA_TERMS
from .distance import distance_map
from .initial import best_scale, closest_point_field, initial_forces, rms_force
from .loads import LOAD_MODELS
from .misfit import DataMisfit, SurfaceMisfit
from .parameters import ParameterSpace
from .problem import RegistrationProblem
from .roles import label_roles
from .selection import full_levels, kept_columns, screen, wall_columns, with_levels
from .walls import OUTER


@dataclass
class Setup:
    """Everything a registration needs, made by build().

    roles: the Roles of the regions; organ_nodes {label: (nodes, weights)} and force_mask
    (bool per node) in the distributed numbering, on every rank; maps: {label: DistanceMap};
    x0: the initial parameters (after setup_for: the fit's x carried over); rms_before:
    {label: RMS surface distance (mm)} at u = 0; init_scale: the factor of the initial loads
    (taoreg.inverse.initial.best_scale); load_choice: the selection's LoadChoice, full its
    candidate of every wall in every mode (params, problem, roles, nodes) (None: no selection).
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
    load_choice: object = None  # the selection's LoadChoice (None: the loads as the settings give them)
    full: tuple = None  # the selection's candidate of every wall in every mode: (params, problem, roles, nodes)


def build(comm, settings, mesh, reference_surfaces, images=None, pairs=None, log=print):
    """Collective.  mesh: TetMesh (rank 0); reference_surfaces: {label: Surface} (rank 0),
    one per organ; images: ImageData for an image term, pairs: (moving, reference) points
    (k, 3) for a landmark-pair term (rank 0; None: no such term)."""
    timing = {}
    roles, nodes = on_root(comm, surface_roles, mesh, reference_surfaces, settings) or (None, None)
    roles = comm.bcast(roles, root=0)
    t = time.perf_counter()
    maps = distance_maps(comm, reference_surfaces, settings)
    stage_end(timing, "distance_maps", t)

    t = time.perf_counter()
    need_F0 = settings.init == "distance" or not settings.force_scale  # F0 also gives the force unit
    prescribed = on_root(comm, lambda: closest_point_field(mesh, nodes["organ_nodes"], maps, settings.init_smoothing)
                         if need_F0 else None)
    m = settings.model
    if m.material != "linear" and settings.energy_penalty:
        raise InputError("`energy_penalty` needs the linear material (it is u^T K u / 2)", collective=True)
    model = make_model(comm, mesh, nodes["fixed"] if comm.rank == 0 else None, m, variable_poisson=roles.poisson)
    if galerkin_applies(settings, roles):
        model.reduce()  # every solve's solution joins its Galerkin basis (taoreg.inverse.rounds)
    organ_nodes, force_mask = bcast_on_root(comm, distributed_nodes, nodes, model.lm)
    misfit = DataMisfit(SurfaceMisfit(model.lm, organ_nodes, maps),
                        data_terms(comm, settings, mesh, model, roles, dict(images=images, landmark_pairs=pairs),
                                   nodes, log))
    d = model.scatter_nodal(prescribed) if need_F0 else None
    start = parametrize(comm, settings, mesh, model, misfit, roles, nodes, force_mask, d)
    choice = full = None
    if selecting(settings):
        full = (start[0], start[1], roles, nodes)
        start[0].load_levels = full_levels(settings, roles)
        choice, roles, nodes, force_mask, chosen = select_walls(comm, settings, mesh, model, misfit, full, d,
                                                                start[2])
        if chosen is not None:
            start[2].destroy()
            carry_solves(start[1], chosen[1])
            start = chosen
    if d is not None:
        d.destroy()
    params, problem, x0, init_scale = start
    zero = model.vec()
    misfit(zero)
    zero.destroy()
    rms_before, rms_before_total = misfit.rms(), misfit.total_rms()
    stage_end(timing, "setup", t)
    return Setup(model, misfit, params, problem, roles, organ_nodes, force_mask, maps, x0, rms_before, timing,
                 init_scale, rms_before_total, choice, full)


def distance_maps(comm, reference_surfaces, settings):
    """Collective: {label: DistanceMap} of the reference surfaces (rank 0's) on every rank, the
    organs dealt over the ranks by the volume of their grids (parallel.shared)."""
    surfaces_ = comm.bcast(list(reference_surfaces.items()) if comm.rank == 0 else None, root=0)
    margin = settings.distance_margin

    def volume(item):
        v = item[1].vertices
        return float(np.prod(v.max(axis=0) - v.min(axis=0) + 2 * margin))

    maps = shared(comm, lambda item: distance_map(item[1].vertices, item[1].triangles, settings.distance_spacing,
                                                  margin), surfaces_, cost=volume)
    return {label: m for (label, _), m in zip(surfaces_, maps)}


def parametrize(comm, settings, mesh, model, misfit, roles, nodes, force_mask, d, levels=None, scale=None):
    """Collective: the load model of the roles (of its walls' first levels[wall] modes, when
    given: the selection's), the ParameterSpace, the problem and the initial guess x0 with
    the scale of its loads; d the closest-point displacements (a Vec) when the initial guess
    or the force unit needs them; scale: the load unit (default: the initial loads' RMS; the
    selection keeps its full candidate's, so that x's load entries mean the same in both)."""
    E0, E_min, E_max = moduli(model.labels, settings, roles.estimate)
    if levels is not None:
        walls = [k for l, k in levels.items() if l != OUTER]
        settings = settings.replace(pressure_modes=max(walls + [1]), boundary_modes=levels.get(OUTER, 0))
    loads = LOAD_MODELS[settings.loads](comm, settings, mesh, roles, nodes, model.lm, force_mask)
    if levels is not None:
        loads = loads.restricted(kept_columns(loads.terms, levels))
    params = ParameterSpace(model.lm, model.labels, E0, roles.estimate, E_min, E_max, loads, nu0=model.poisson,
                            estimate_nu=roles.poisson, nu_min=settings.poisson_min, nu_max=settings.poisson_max)
    params.load_levels = None if levels is None else dict(levels)
    F0 = None
    if d is not None:
        F0, u0 = initial_forces(model, params, E0, force_mask, d)
        u0.destroy()
    params.force_scale = scale or settings.force_scale or rms_force(comm, F0, loads.n_params) or 1.0
    problem = RegistrationProblem(model, misfit, params, settings.force_penalty, settings.gradient,
                                  energy_penalty=settings.energy_penalty)
    x0 = params.initial(F0 if settings.init == "distance" else None)
    init_scale = best_scale(problem, x0) if settings.init == "distance" and d is not None else 0.0
    return [params, problem, x0, init_scale]


def galerkin_applies(settings, roles):
    """Whether the fits run on the Galerkin model (`galerkin`, taoreg.fem.galerkin): for the
    linear material with the Poisson ratios given (K linear in E) and a load model of few
    parameters (pressures: every parameter's Gauss-Newton column goes into the basis)."""
    return (settings.optimizer.galerkin and settings.model.material == "linear" and not roles.poisson
            and settings.loads == "pressure")


def selecting(settings):
    """Whether the loads are chosen from the data (`load_selection`): for the pressure model,
    given a contour uncertainty to measure the residuals against, and without the force and
    energy penalties (the screen's quadratic model is of the surface misfit alone)."""
    return (bool(settings.load_selection) and settings.loads == "pressure" and bool(settings.contour_uncertainty)
            and not settings.force_penalty and not settings.energy_penalty)


def select_walls(comm, settings, mesh, model, misfit, full, d, x):
    """Collective: the selection's LoadChoice (taoreg.inverse.selection.screen of the full
    candidate (params, problem, roles, nodes) at its x) with the roles, nodes and force mask
    of the walls it keeps and their start (candidate's)."""
    params, problem = full[:2]
    choice = screen(problem, x, settings.contour_uncertainty, wall_columns(params.loads.terms),
                    named=settings.force_labels is not None)
    return (choice,) + candidate(comm, settings, mesh, model, misfit, full, d, choice.levels)


def candidate(comm, settings, mesh, model, misfit, full, d, levels):
    """Collective: the roles, nodes (rank 0), force mask (distributed) and start (parametrize's;
    None when the levels are every wall in every mode: the full candidate is the model) of the
    walls and modes `levels` of the full candidate (params, problem, roles, nodes)."""
    params, _, roles, nodes = full
    if levels == full_levels(settings, roles):
        return roles, nodes, distributed_force_mask(comm, model, nodes), None
    roles = replace(roles, force=tuple(sorted(l for l, k in levels.items() if k and l != OUTER)))
    outer = bool(levels.get(OUTER))  # the outer boundary is loaded apart (walls.OUTER)
    nodes = on_root(comm, lambda: dict(nodes, force_mask=force_mask_of(mesh, roles, nodes["organ_nodes"],
                                                                       nodes["fixed"], empty=outer)))
    force_mask = distributed_force_mask(comm, model, nodes)
    return roles, nodes, force_mask, parametrize(comm, settings, mesh, model, misfit, roles, nodes, force_mask, d,
                                                 levels, params.force_scale)


def carry_solves(src, dst):
    """Add the solves of the problem src to those of dst (the selection's fits are one run)."""
    if src is not dst:
        for name in ("forward_solves", "adjoint_solves", "sensitivity_solves"):
            setattr(dst, name, getattr(dst, name) + getattr(src, name))
            setattr(src, name, 0)


def distributed_force_mask(comm, model, nodes):
    """The force mask of nodes (rank 0's dict) in the distributed numbering, on every rank."""
    return bcast_on_root(comm, distributed_nodes, nodes, model.lm)[1]


def setup_for(comm, settings, mesh, s, levels, x):
    """Collective: the Setup of the walls and modes `levels` of s's full candidate, and its x
    started from the fit x of s (its E, and the loads of the terms both have); s is kept."""
    params, problem = s.full[:2]
    xf = params.vec()
    transfer(comm, s.params, x, params, xf)
    roles, _, force_mask, chosen = candidate(comm, settings, mesh, s.model, s.misfit, s.full, None, levels)
    if chosen is None:
        chosen = [params, problem, xf]
    else:
        transfer(comm, params, xf, chosen[0], chosen[2])
        xf.destroy()
    if s.params.held:  # what a refit held stays held
        chosen[0].refits = s.params.refits
        chosen[0].hold(dict(s.params.held), chosen[2])
    carry_solves(s.problem, chosen[1])
    return replace(s, params=chosen[0], problem=chosen[1], roles=roles, force_mask=force_mask, x0=chosen[2],
                   load_choice=with_levels(s.load_choice, levels)), chosen[2]


def release(s, x):
    """Destroy what the Setup s made for its own walls (not its full candidate's) and x."""
    if s.problem is not s.full[1]:
        for o in (s.problem, s.params):
            o.destroy()
    x.destroy()


def transfer(comm, src, x_src, dst, x_dst):
    """x_dst (of ParameterSpace dst) from x_src (of src): the material entries, and the load
    entries of the terms both load models have (zero for the others).  The pressure models'
    entries live on rank 0, in the same load unit (select_walls)."""
    if comm.rank == 0:
        a, b = x_src.getArray(readonly=True), x_dst.getArray()
        n = src.n_E_local
        b[:] = 0.0
        b[:n] = a[:n]
        position = {t: j for j, t in enumerate(src.loads.terms)}
        for j, t in enumerate(dst.loads.terms):
            if t in position:
                b[n + j] = a[n + position[t]]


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
    force_mask = force_mask_of(mesh, roles, organ_nodes, fixed)
    return roles, dict(fixed=fixed, organ_nodes=organ_nodes, force_mask=force_mask)


def force_mask_of(mesh, roles, organ_nodes, fixed, empty=False):
    """Rank 0: bool per node (file order), True at the nodes that bear loads: the surface
    nodes of roles.force, less the fixed nodes and a passive organ's surface (none at all is
    refused unless `empty`: the outer boundary carries the loads)."""
    force_mask = np.zeros(len(mesh.points), dtype=bool)
    for l in roles.force:
        force_mask[organ_nodes[l][0] if l in organ_nodes else surfaces.organ_surface_nodes(mesh, l)[0]] = True
    # A passive organ (matched, but not in the force labels) takes no force anywhere on its
    # surface, also where it touches a force-bearing organ.
    for l in organ_nodes:
        if l not in roles.force:
            force_mask[organ_nodes[l][0]] = False
    force_mask &= ~fixed
    if not force_mask.any() and not empty:
        raise InputError("no force node: every surface node of `force_labels` is fixed")
    return force_mask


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


