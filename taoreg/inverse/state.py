"""The state of a registration after a phase: what a checkpoint holds, and resuming from it.

The state is independent of the partition: E per label and the forces per force node, by
node index of the moving mesh as read, so that a run can resume on any number of ranks.
"""
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..parallel import on_root


@dataclass
class RegistrationState:
    """E and the forces after a phase of the alternating scheme, and where the run stood.

    labels, E: every region label and its modulus (kPa); force_nodes: the force nodes as
    indices of the mesh as read (sorted), forces: (k, 3) their forces (mN); force_scale:
    the force unit of the optimization variables; cycle, phase, cycle_start_objective
    (NaN: none): the phase just finished; history, reasons: the optimizer's records so far;
    forward_solves, adjoint_solves: the solves so far; n_nodes, n_tets: the mesh's size;
    source: where the state came from, for messages ("checkpoint out/checkpoint.h5").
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


def capture(params, forward, x, cycle, phase, cycle_start, optimizer, problem):
    """Collective: the state at x after a phase, on rank 0 (None on the other ranks)."""
    E = params.E(x)
    lm = forward.lm
    parts = forward.comm.gather((params.force_local + lm.lo, params.forces_owned(x).copy()), root=0)
    if forward.comm.rank != 0:
        return None
    nodes = lm.new2old[np.concatenate([p[0] for p in parts])]
    F = np.concatenate([p[1] for p in parts]).reshape(-1, 3)
    order = np.argsort(nodes)
    return RegistrationState(
        labels=np.asarray(params.labels), E=E, force_nodes=nodes[order], forces=F[order],
        force_scale=params.force_scale, cycle=cycle, phase=phase,
        cycle_start_objective=np.nan if cycle_start is None else cycle_start,
        history=list(optimizer.history), reasons=list(optimizer.reasons),
        forward_solves=problem.forward_solves, adjoint_solves=problem.adjoint_solves,
        n_nodes=lm.n_nodes, n_tets=lm.n_elements)


def check(state, params, n_nodes, n_tets, force_nodes):
    """Rank 0: refuse a state of another mesh, other force nodes or other regions."""
    if state.n_nodes != n_nodes or state.n_tets != n_tets:
        raise InputError(f"{state.source} belongs to another mesh ({state.n_nodes} nodes, "
                         f"{state.n_tets} tetrahedra; this one has {n_nodes}, {n_tets})")
    if not np.array_equal(np.sort(state.force_nodes), np.sort(force_nodes)):
        raise InputError(f"{state.source} has other force nodes than this run "
                         f"(`force_labels` or the mesh differ)")
    if not np.array_equal(state.labels, params.labels):
        raise InputError(f"{state.source} has other region labels than this mesh")
    if not np.all(np.isfinite(state.E)) or not np.all(np.isfinite(state.forces)):
        raise InputError(f"{state.source} holds non-finite values")


def restore(comm, state, params, forward, x, force_nodes):
    """Collective: put the state's E and forces into x and its force unit into params.

    state: on rank 0 (None elsewhere); force_nodes: rank 0, the run's force nodes as indices
    of the mesh as read.  Returns the state on every rank."""
    lm = forward.lm
    on_root(comm, check, state, params, lm.n_nodes, lm.n_elements, force_nodes)
    params.force_scale = float(comm.bcast(state.force_scale if comm.rank == 0 else None, root=0))
    full = None
    if comm.rank == 0:
        full = np.zeros((lm.n_nodes, 3))
        full[state.force_nodes] = state.forces
    v = forward.scatter_nodal(full)
    F = v.getArray(readonly=True).reshape(-1, 3)[params.force_local].copy()
    v.destroy()
    state = comm.bcast(state, root=0)
    a = x.getArray()
    a[:params.n_E_local] = (state.E[params.est] / params.E0[params.est])[:params.n_E_local]
    a[params.n_E_local:] = F.ravel() / params.force_scale
    return state
