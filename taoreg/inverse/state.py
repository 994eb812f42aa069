"""The state of a registration after a phase: what a checkpoint holds, and resuming from it.

The state is independent of the partition: E per label and the loads, nodal forces by node
index of the moving mesh as read (or the pressures, which live on rank 0), so that a run can
resume on any number of ranks.
"""
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from ..parallel import on_root


@dataclass
class RegistrationState:
    """E and the loads after a phase of the alternating scheme, and where the run stood.

    labels, E: every region label and its modulus (kPa); load_model: "nodal" or "pressure";
    force_nodes: the force nodes as indices of the mesh as read (sorted), forces: (k, 3)
    their forces (mN) (nodal loads); coefficients: the pressures (kPa) (pressure loads);
    force_scale: the unit of the load parameters; cycle, phase, cycle_start_objective (NaN:
    none): the phase just finished; history, reasons: the optimizer's records so far;
    forward_solves, adjoint_solves: the solves so far; n_nodes, n_tets: the mesh's size;
    source: where the state came from, for messages ("checkpoint out/checkpoint.h5"); nu:
    the Poisson ratio per label (empty: none estimated, or a checkpoint from before);
    settings: the record of the run's settings (taoreg.app.checkpoint.settings_record);
    inputs: the record of its input files (taoreg.app.checkpoint.input_record).
    """

    labels: np.ndarray
    E: np.ndarray
    force_nodes: np.ndarray
    forces: np.ndarray
    force_scale: float
    cycle: int
    phase: str
    cycle_start_objective: float
    history: list
    reasons: list
    forward_solves: int
    adjoint_solves: int
    n_nodes: int
    n_tets: int
    source: str = "the saved state"
    load_model: str = "nodal"
    coefficients: np.ndarray = field(default_factory=lambda: np.zeros(0))
    settings: dict = field(default_factory=dict)
    nu: np.ndarray = field(default_factory=lambda: np.zeros(0))
    inputs: dict = field(default_factory=dict)


def capture(params, forward, x, cycle, phase, cycle_start, optimizer, problem):
    """Collective: the state at x after a phase, on rank 0 (None on the other ranks)."""
    E = params.E(x)
    nu = params.nu(x)
    lm = forward.lm
    loads = params.loads
    if loads.per_node:
        parts = forward.comm.gather((params.force_local + lm.lo, params.forces_owned(x).copy()), root=0)
    else:
        coefficients = params.load_values(x).copy()
    if forward.comm.rank != 0:
        return None
    if loads.per_node:
        nodes = lm.new2old[np.concatenate([p[0] for p in parts])]
        F = np.concatenate([p[1] for p in parts]).reshape(-1, 3)
        order = np.argsort(nodes)
        nodal = dict(force_nodes=nodes[order], forces=F[order])
    else:
        nodal = dict(force_nodes=np.zeros(0, dtype=np.int64), forces=np.zeros((0, 3)), coefficients=coefficients)
    return RegistrationState(
        labels=np.asarray(params.labels), E=E, nu=np.zeros(0) if nu is None else nu, **nodal, load_model=loads.kind,
        force_scale=params.force_scale, cycle=cycle, phase=phase,
        cycle_start_objective=np.nan if cycle_start is None else cycle_start,
        history=list(optimizer.history), reasons=list(optimizer.reasons),
        forward_solves=problem.forward_solves, adjoint_solves=problem.adjoint_solves,
        n_nodes=lm.n_nodes, n_tets=lm.n_elements)


def check(state, params, n_nodes, n_tets, force_nodes):
    """Rank 0: refuse a state of another mesh, other loads or other regions."""
    if state.n_nodes != n_nodes or state.n_tets != n_tets:
        raise InputError(f"{state.source} belongs to another mesh ({state.n_nodes} nodes, "
                         f"{state.n_tets} tetrahedra; this one has {n_nodes}, {n_tets})")
    if state.load_model != params.loads.kind:
        raise InputError(f"{state.source} has {state.load_model} loads, this run {params.loads.kind} (`loads`)")
    if params.loads.per_node and not np.array_equal(np.sort(state.force_nodes), np.sort(force_nodes)):
        raise InputError(f"{state.source} has other force nodes than this run "
                         f"(`force_labels` or the mesh differ)")
    if not params.loads.per_node and len(state.coefficients) != params.loads.n_params:
        raise InputError(f"{state.source} has {len(state.coefficients)} load parameters, this run "
                         f"{params.loads.n_params} (`force_labels`, `pressure_modes` or `boundary_modes` differ)")
    if not np.array_equal(state.labels, params.labels):
        raise InputError(f"{state.source} has other region labels than this mesh")
    if len(params.est_nu) and len(state.nu) != len(params.labels):
        raise InputError(f"{state.source} has no Poisson ratios, this run estimates them (`estimate_poisson`)")
    if not all(np.all(np.isfinite(a)) for a in (state.E, state.forces, state.coefficients, state.nu)):
        raise InputError(f"{state.source} holds non-finite values")


def restore(comm, state, params, forward, x, force_nodes):
    """Collective: put the state's E and loads into x and its load unit into params.

    state: on rank 0 (None elsewhere); force_nodes: rank 0, the run's force nodes as indices
    of the mesh as read.  Returns the state on every rank."""
    lm = forward.lm
    on_root(comm, check, state, params, lm.n_nodes, lm.n_elements, force_nodes)
    params.force_scale = float(comm.bcast(state.force_scale if comm.rank == 0 else None, root=0))
    if params.loads.per_node:
        full = None
        if comm.rank == 0:
            full = np.zeros((lm.n_nodes, 3))
            full[state.force_nodes] = state.forces
        v = forward.scatter_nodal(full)
        loads = v.getArray(readonly=True).reshape(-1, 3)[params.force_local].copy().ravel()
        v.destroy()
    state = comm.bcast(state, root=0)
    if not params.loads.per_node:
        loads = state.coefficients[:params.loads.n_local]
    a = x.getArray()
    a[:params.n_E_local] = params.material_entries(state.E, state.nu if len(state.nu) else None)[:params.n_E_local]
    a[params.n_E_local:] = loads / params.force_scale
    return state
