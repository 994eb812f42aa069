"""The initial guess of the forces (seed section 2.2).

The closest-point vectors of the surface nodes to their reference surfaces are prescribed
as displacements at the force nodes, and the model is solved with E0; the reaction forces
K u0 at those nodes are the initial forces F0.

Closest points of neighbouring nodes can disagree sharply (a faceted or staircase reference
surface, a node shared by two organs), and prescribing such jagged displacements inverts
elements next to the surface.  So the vectors are first smoothed over the organ surfaces
(init_smoothing iterations of averaging with the surface neighbours; 0 keeps them).
"""
import numpy as np

from .surfaces import organ_faces, vertex_adjacency

# The initial forces: the reactions to the smoothed closest-point displacements, or zero.
INITS = ("distance", "zero")


def closest_point_field(mesh, organ_nodes, maps, smoothing):
    """(n, 3) vectors to the closest reference points at the organs' surface nodes (zero elsewhere),
    averaged over the organs a node belongs to, then smoothed along the surfaces.  Rank 0."""
    n = len(mesh.points)
    D, count = np.zeros((n, 3)), np.zeros(n)
    for label, (nodes, _) in organ_nodes.items():
        D[nodes] += maps[label].closest_point_vectors(mesh.points[nodes])
        count[nodes] += 1
    on = count > 0
    D[on] /= count[on, None]
    if smoothing > 0:
        faces = np.concatenate([organ_faces(mesh, label) for label in organ_nodes])
        A = vertex_adjacency(n, faces)
        degree = np.maximum(np.asarray(A.sum(axis=1)).ravel(), 1.0)
        for _ in range(smoothing):
            D[on] = 0.5 * D[on] + 0.5 * (A @ D)[on] / degree[on, None]
    return D


def initial_forces(forward, params, E0, force_mask, d):
    """The initial load parameters (this rank's entries, in the load model's unit) and the
    displacement u0 (a Vec): the reaction forces at the force nodes, or for a pressure load
    model the pressures whose loads come closest to them.

    force_mask: bool per global node (distributed numbering), True at force nodes;
    d: Vec of the prescribed displacements (used at the force nodes only).
    """
    forward.set_E(E0)
    u0 = forward.vec()
    reaction = forward.solve_prescribed(force_mask, d, forward.vec(), u0)
    F0 = params.loads.entries_of(reaction)
    reaction.destroy()
    return F0, u0


def rms_force(comm, values, count):
    """RMS of `count` load parameters, this rank's `values` among them (collective)."""
    total = comm.allreduce(float(np.sum(np.asarray(values) ** 2)))
    return float(np.sqrt(total / max(count, 1)))
