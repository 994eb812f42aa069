"""checkpoint.h5: the state of a registration after each phase, and resuming from it.

The state is stored independently of the partition: E per label and the forces per force
node, by node index of the moving mesh as read, so that a run can resume on any number of
ranks.  Rank 0 writes it under a temporary name and renames it, so a killed run leaves the
previous checkpoint intact.  With BLMVM's quasi-Newton memory recycled between phases
(-tao_blmvm_recycle, the default), a resumed run starts that memory afresh, so it follows a
slightly different path from an uninterrupted one; with -tao_blmvm_recycle 0 every phase is
a fresh restart and the resumed run is the uninterrupted one.
"""
import json
import os

import numpy as np

from ..errors import InputError

VERSION = 1


def gather_forces(params, forward, x):
    """Rank 0: (file-order node index of each force node, forces (k, 3) mN), sorted by node."""
    lm = forward.lm
    parts = forward.comm.gather((params.force_local + lm.lo, params.forces_owned(x).copy()), root=0)
    if forward.comm.rank != 0:
        return None, None
    nodes = lm.new2old[np.concatenate([p[0] for p in parts])]
    F = np.concatenate([p[1] for p in parts]).reshape(-1, 3)
    order = np.argsort(nodes)
    return nodes[order], F[order]


def write(path, params, forward, x, cycle, phase, cycle_start, optimizer, problem, n_tets):
    """Collective; rank 0 writes."""
    import h5py

    E = params.E(x)
    nodes, F = gather_forces(params, forward, x)
    if forward.comm.rank != 0:
        return
    tmp = os.path.join(os.path.dirname(path) or ".", f".{os.path.basename(path)}.tmp")
    with h5py.File(tmp, "w") as h5:
        h5.attrs.update(version=VERSION, cycle=cycle, phase=phase,
                        cycle_start_objective=np.nan if cycle_start is None else cycle_start,
                        n_nodes=forward.lm.n_nodes, n_tets=n_tets, force_scale=params.force_scale,
                        forward_solves=problem.forward_solves, adjoint_solves=problem.adjoint_solves)
        h5["labels"] = np.asarray(params.labels)
        h5["E"] = E
        h5["force_nodes"] = nodes
        h5["forces"] = F
        h5["history"] = json.dumps(optimizer.history)
        h5["reasons"] = json.dumps(optimizer.reasons)
    os.replace(tmp, path)


def read(path):
    """Rank 0: the checkpoint as a dict; a clear error for a missing, corrupt or foreign file."""
    import h5py

    if not os.path.isfile(path):
        raise InputError(f"checkpoint {path} does not exist (-taoreg_restart)")
    try:
        with h5py.File(path, "r") as h5:
            if h5.attrs.get("version") != VERSION:
                raise InputError(f"{path} is not a taoreg checkpoint (or of another version)")
            out = {k: h5.attrs[k] for k in h5.attrs}
            for k in ("labels", "E", "force_nodes", "forces"):
                out[k] = h5[k][()]
            # JSON keys are strings: the labels of the history's E and RMS become ints again
            out["history"] = [dict(e, E={int(k): v for k, v in e["E"].items()},
                                   rms_by_organ={int(k): v for k, v in e["rms_by_organ"].items()})
                              for e in json.loads(h5["history"][()])]
            out["reasons"] = [tuple(r) for r in json.loads(h5["reasons"][()])]
    except InputError:
        raise
    except Exception as exc:  # h5py raises OSError, KeyError, ... for damaged files
        raise InputError(f"cannot read checkpoint {path}: {str(exc).splitlines()[0] if str(exc) else 'corrupt'}") from None
    if not np.all(np.isfinite(out["E"])) or not np.all(np.isfinite(out["forces"])):
        raise InputError(f"checkpoint {path} holds non-finite values")
    return out


def restore(state, params, forward, x, mesh_nodes, n_tets, force_nodes_file, path):
    """Collective: put the checkpoint's E and forces into x.  state: read() on rank 0, None elsewhere."""
    comm = forward.comm
    params.force_scale = float(comm.bcast(state["force_scale"] if comm.rank == 0 else None, root=0))
    full = None
    if comm.rank == 0:
        if state["n_nodes"] != mesh_nodes or state["n_tets"] != n_tets:
            raise InputError(f"checkpoint {path} belongs to another mesh ({state['n_nodes']} nodes, "
                             f"{state['n_tets']} tetrahedra; this one has {mesh_nodes}, {n_tets})")
        if not np.array_equal(np.sort(state["force_nodes"]), np.sort(force_nodes_file)):
            raise InputError(f"checkpoint {path} has other force nodes than this run "
                             f"(-taoreg_force_labels or the mesh differ)")
        if not np.array_equal(state["labels"], params.labels):
            raise InputError(f"checkpoint {path} has other region labels than this mesh")
        full = np.zeros((mesh_nodes, 3))
        full[state["force_nodes"]] = state["forces"]
    v = forward.scatter_nodal(full)
    F = v.getArray(readonly=True).reshape(-1, 3)[params.force_local].copy()
    v.destroy()
    E = comm.bcast(state["E"] if comm.rank == 0 else None, root=0)
    a = x.getArray()
    a[:params.n_E_local] = (E[params.est] / params.E0[params.est])[:params.n_E_local]
    a[params.n_E_local:] = F.ravel() / params.force_scale
