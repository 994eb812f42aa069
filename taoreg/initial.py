"""The initial guess of the forces (seed section 2.2).

The closest-point vectors of the force nodes to their reference surfaces are prescribed
as displacements and the model is solved with E0; the reaction forces K u0 at those
nodes are the initial forces F0.
"""
import numpy as np


def initial_forces(forward, misfit, params, E0, force_mask):
    """F0 at this rank's force nodes ((n_force_local, 3), mN) and the displacement u0 (a Vec).

    force_mask: bool per global node (distributed numbering), True at force nodes.
    """
    forward.set_E(E0)
    idx, vec = misfit.closest_point_vectors()
    d = forward.vec()
    da = d.getArray().reshape(-1, 3)
    da[idx] = vec
    # Force nodes that are no matched organ's surface node keep their place (d = 0).
    keep = np.zeros(len(da), dtype=bool)
    keep[params.force_local] = True
    da[~keep] = 0.0
    u0 = forward.vec()
    reaction = forward.solve_prescribed(force_mask, d, forward.vec(), u0)
    F0 = reaction.getArray(readonly=True).reshape(-1, 3)[params.force_local].copy()
    reaction.destroy()
    d.destroy()
    return F0, u0


def rms_force(comm, F_owned, n_force_nodes):
    """RMS of the force components over all force nodes (collective)."""
    total = comm.allreduce(float(np.sum(np.asarray(F_owned) ** 2)))
    return float(np.sqrt(total / max(3 * n_force_nodes, 1)))
