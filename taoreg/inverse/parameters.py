"""The optimization parameters x = [E of the estimated regions; 3 force components per force node].

x is a distributed PETSc Vec in scaled units, so that the optimizer sees E and F gradients
of comparable size (the seed notes that E otherwise converges very slowly):

    x_E = E / E0            (one entry per estimated region, on rank 0)
    x_F = F / F_scale       (F in mN; entries on the rank owning the node)

With x_E = E/E0 a unit step changes the displacement by about its own size (u ~ 1/E), and
F_scale is the RMS nodal force of the initial guess, so that a unit step in every force
entry does the same.  Index sets select the E entries and the force entries: the
alternating scheme optimizes over one of them at a time.
"""
import numpy as np
from petsc4py import PETSc


class ParameterSpace:
    """The scaled optimization variables x of a registration, their bounds, index sets and
    conversions to E per label and forces per node (and of gradients back to x)."""

    def __init__(self, lm, labels, E0, estimate, E_min, E_max, force_nodes, force_scale=1.0):
        """labels: all region labels; E0, E_min, E_max: arrays over labels; estimate: labels whose E
        is estimated; force_nodes: sorted global node numbers (distributed numbering) bearing forces."""
        self.comm = lm.comm
        self.labels = np.asarray(labels)
        self.E0 = np.asarray(E0, dtype=float)
        self.E_min, self.E_max = np.asarray(E_min, dtype=float), np.asarray(E_max, dtype=float)
        self.est = np.searchsorted(self.labels, sorted(estimate))  # indices into labels
        self.n_E = len(self.est)
        self.force_scale = float(force_scale)
        own = (force_nodes >= lm.lo) & (force_nodes < lm.hi)
        self.force_local = force_nodes[own] - lm.lo  # owned-node indices of this rank's force nodes
        self.n_force_nodes = len(force_nodes)
        rank0 = self.comm.rank == 0
        self.n_E_local = self.n_E if rank0 else 0
        nloc = self.n_E_local + 3 * len(self.force_local)
        self.x_template = PETSc.Vec().createMPI((nloc, PETSc.DECIDE), comm=PETSc.COMM_WORLD)
        self.size = self.x_template.getSize()
        lo, hi = self.x_template.getOwnershipRange()
        self.is_E = PETSc.IS().createGeneral(np.arange(lo, lo + self.n_E_local, dtype=PETSc.IntType),
                                             comm=PETSc.COMM_WORLD)
        self.is_F = PETSc.IS().createGeneral(np.arange(lo + self.n_E_local, hi, dtype=PETSc.IntType),
                                             comm=PETSc.COMM_WORLD)

    # ---------------------------------------------------------------- vectors
    def vec(self):
        v = self.x_template.duplicate()
        v.set(0.0)
        return v

    def initial(self, F0_owned=None):
        """x with E = E0 and forces F0 (an (n_force_local, 3) array), or zero forces."""
        x = self.vec()
        a = x.getArray()
        a[:self.n_E_local] = 1.0
        if F0_owned is not None:
            a[self.n_E_local:] = np.asarray(F0_owned).ravel() / self.force_scale
        return x

    def bounds(self):
        lb, ub = self.vec(), self.vec()
        la, ua = lb.getArray(), ub.getArray()
        la[:], ua[:] = PETSc.NINFINITY, PETSc.INFINITY
        if self.n_E_local:
            la[:self.n_E] = self.E_min[self.est] / self.E0[self.est]
            ua[:self.n_E] = self.E_max[self.est] / self.E0[self.est]
        return lb, ub

    # ---------------------------------------------------------------- x -> physical
    def E(self, x):
        """Young's modulus of every label (collective: the E entries live on rank 0)."""
        E = self.E0.copy()
        xe = x.getArray(readonly=True)[:self.n_E_local].copy() if self.comm.rank == 0 else None
        xe = self.comm.bcast(xe, root=0)
        E[self.est] = xe * self.E0[self.est]
        return E

    def forces_owned(self, x):
        """(n_force_local, 3) nodal forces (mN) of this rank's force nodes."""
        return x.getArray(readonly=True)[self.n_E_local:].reshape(-1, 3) * self.force_scale

    def force_vector(self, x, f):
        """Write the nodal forces of x into the dof Vec f (zero elsewhere)."""
        f.set(0.0)
        f.getArray().reshape(-1, 3)[self.force_local] = self.forces_owned(x)
        return f

    # ---------------------------------------------------------------- gradients
    def gradient(self, g, dPhi_dE, dPhi_dF_owned):
        """Assemble dPhi/dx from dPhi/dE (over estimated regions) and dPhi/dF ((n_force_local, 3))."""
        a = g.getArray()
        if self.n_E_local:
            a[:self.n_E] = dPhi_dE * self.E0[self.est]
        a[self.n_E_local:] = np.asarray(dPhi_dF_owned).ravel() * self.force_scale
        return g

    def destroy(self):
        for o in (self.x_template, self.is_E, self.is_F):
            o.destroy()
