"""The forward model: a distributed mesh, K(E), boundary conditions and the solver, wired together.

Vectors are PETSc Vecs over the dofs in the distributed numbering (node-major, 3 per node);
`scatter_nodal` and `gather_nodal` convert to and from (n, 3) arrays in the order of the
mesh as read, on rank 0.
"""
import numpy as np
from petsc4py import PETSc

from ..labels import region_values
from ..mesh.distribute import distribute
from .solver import DIRECT_MAX_TETS, ElasticSolver
from .stiffness import Stiffness


class ForwardModel:
    def __init__(self, comm, mesh, fixed, poisson, partition="petsc", direct_max_tets=DIRECT_MAX_TETS):
        """Collective.  mesh and fixed (bool per node, file order) are given on rank 0 only.
        Meshes of up to direct_max_tets tetrahedra are solved by a Cholesky factorization by
        default, larger ones by CG + GAMG (see solver.py)."""
        self.comm = comm
        self.mesh = mesh  # rank 0 only
        self.lm = distribute(comm, mesh, partition)
        self.labels = self.lm.labels
        self.poisson = region_values(self.labels, poisson, "poisson", -1.0, 0.5)
        fixed_new = comm.bcast(self.lm.to_new(fixed) if comm.rank == 0 else None, root=0)
        self.fixed = fixed_new
        self.stiffness = Stiffness(self.lm, self.poisson, fixed_new)
        self.direct = self.lm.n_elements <= direct_max_tets
        self.solver = ElasticSolver(self.stiffness.mat, self.lm.owned_coords, direct=self.direct)
        self.K = self.stiffness.mat

    @property
    def E(self):
        return self.stiffness.E

    def set_E(self, E):
        """E: one Young's modulus (kPa) per label in self.labels."""
        return self.stiffness.set_E(E)

    def vec(self):
        v = self.K.createVecRight()
        v.set(0.0)
        return v

    def scatter_nodal(self, values, out=None):
        """(n, 3) nodal array on rank 0, file order -> Vec over the distributed dofs."""
        lm = self.lm
        parts = None
        if self.comm.rank == 0:
            new = lm.to_new(np.asarray(values, dtype=np.float64))
            parts = [new[lm.starts[p]:lm.starts[p + 1]].ravel() for p in range(self.comm.size)]
        mine = self.comm.scatter(parts, root=0)
        v = out if out is not None else self.vec()
        v.getArray()[:] = mine
        return v

    def gather_nodal(self, vec):
        """Vec over the dofs -> (n, 3) array in file order on rank 0 (None elsewhere)."""
        parts = self.comm.gather(vec.getArray(readonly=True).copy(), root=0)
        if self.comm.rank == 0:
            return self.lm.to_old(np.concatenate(parts).reshape(-1, 3))
        return None

    def gather_cells(self, values):
        """Per-local-element values -> array over all elements in file order on rank 0."""
        lm = self.lm
        parts = self.comm.gather((lm.elem_ids, np.asarray(values)), root=0)
        if self.comm.rank == 0:
            out = np.empty(lm.n_elements, dtype=np.asarray(values).dtype)
            for ids, v in parts:
                out[ids] = v
            return out
        return None

    def solve(self, f, u, what="forward"):
        """K(E) u = f with the fixed dofs of f taken as zero."""
        self.zero_fixed(f)
        return self.solver.solve(f, u, what, coefficients=self.E)

    def solve_prescribed(self, nodes, d, f, u, prefix="prescribed_"):
        """K u = f with u = d at the dofs of `nodes` (and 0 at fixed nodes).

        nodes: bool per global node (distributed numbering); d, f, u: Vecs.  Returns the
        reaction forces K u - f, non-zero only at the prescribed dofs.  The lifting of the
        prescribed values into the right-hand side is PETSc's MatZeroRowsColumns; the
        system has its own solver, tuned under `prefix` (-prescribed_ksp_type, ...).
        """
        lm = self.lm
        own = nodes[lm.lo:lm.hi] & ~self.stiffness.fixed_owned
        rows = (3 * (np.flatnonzero(own) + lm.lo)[:, None] + np.arange(3)).ravel()
        A = self.K.duplicate(copy=True)
        b, x = f.copy(), d.copy()
        self.zero_fixed(b)
        self.zero_fixed(x)
        # A diagonal of K's size keeps the lifted system as well conditioned as K.
        kdiag = self.K.getDiagonal()
        diag = kdiag.sum() / kdiag.getSize()
        kdiag.destroy()
        A.zeroRowsColumns(rows.astype(PETSc.IntType), diag=diag, x=x, b=b)
        solver = ElasticSolver(A, lm.owned_coords, prefix, direct=self.direct)
        try:
            u.set(0.0)
            solver.solve(b, u, "with prescribed displacements")
        finally:
            solver.destroy()
            A.destroy()
        reaction = self.vec()
        self.K.mult(u, reaction)
        reaction.axpy(-1.0, f)
        self.zero_fixed(reaction)
        return reaction

    def zero_fixed(self, v):
        a = v.getArray().reshape(-1, 3)
        a[self.stiffness.fixed_owned] = 0.0

    def destroy(self):
        self.solver.destroy()
        self.stiffness.destroy()
