"""The initial guess of the forces (seed section 2.2).

The closest-point vectors of the surface nodes to their reference surfaces are prescribed
as displacements at the force nodes, and the model is solved with E0; the reaction forces
K u0 at those nodes are the initial forces F0.

Closest points of neighbouring nodes can disagree sharply (a faceted or staircase reference
surface, a node shared by two organs), and prescribing such jagged displacements inverts
elements next to the surface.  So the vectors are first smoothed over the organ surfaces
(init_smoothing iterations of averaging with the surface neighbours; 0 keeps them).

A load model of few parameters can only come close to those reactions (the pressures whose
loads are nearest them), and on a hard case the resulting displacement was worse than none
(RMS 13 mm against 4.5 mm at u = 0), which sent the first Gauss-Newton steps in E to their
bounds.  So the initial loads are scaled by the a in [0, 2] of least Phi(a c0): u is linear
in the loads and every penalty quadratic, so Phi(a c0) = misfit(a u0) + a^2 penalty(c0),
one solve for the whole search (best_scale).
"""
import numpy as np

from .surfaces import organ_faces, vertex_adjacency

# The initial forces: the reactions to the smoothed closest-point displacements, or zero.
INITS = ("distance", "zero")
# The scales of the initial loads tried by best_scale: steps of 1/20 from 0 to 2 (on a small
# test case the best was 3; on the hard phantom 1/4).
SCALES = np.linspace(0.0, 2.0, 41)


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


def best_scale(problem, x, scales=SCALES):
    """Scale the load entries of x (in place) by the a in `scales` of least Phi(a x_loads),
    E at x's, and return a (collective: one forward solve, then misfit evaluations only).

    Exact for every load model of the linear material: the state is linear in the loads and
    the penalties are quadratic in them (RegistrationProblem's header).  For the neo-Hookean
    material it is the choice of its linearization at rest (the state of K(E) u = F): the
    unscaled loads may be more than the material can carry, the scaled ones a start."""
    problem.linear_state(x)
    u = problem.u.copy()
    penalty = problem._penalty(x)
    au = u.duplicate()
    phis = []
    for a in scales:
        u.copy(au)
        au.scale(a)
        phis.append(problem.misfit(au) + a * a * penalty)
    u.destroy()
    au.destroy()
    a = float(scales[int(np.argmin(phis))])  # the same on every rank: misfit sums are reduced
    arr = x.getArray()
    arr[problem.params.n_E_local:] *= a
    problem.last = problem.best = None  # they hold the unscaled x
    return a
