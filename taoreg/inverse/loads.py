"""Load models: the forces F on the organ surfaces as functions of a few (or many) parameters.

    F = B c        (B: dofs x load parameters; c: the load parameters, in their unit)

- NodalLoads (`loads` nodal, the seed's): 3 force components (mN) per surface node, B = I at
  those dofs.  Any surface can be matched, segmentation noise included, and point loads are
  singular in 3-D elasticity (u ~ 1/r), which is where elements invert.
- PressureLoads (`loads` pressure): a normal pressure (kPa) on each loaded organ's wall (its
  faces against the tissue and the other unmatched regions): a uniform pressure per organ
  and, with more modes, its smooth variation over the wall, in the wall's own smoothest
  distributions (the lowest eigenfunctions of its Laplace-Beltrami operator,
  taoreg.inverse.walls.wall_modes), so that a pressure on part of a wall is a handful of
  parameters too.  The consistent nodal loads of each mode are the integral of p n phi_i over
  the faces (fem.boundary.face_loads).  With `boundary_modes` N, B has 3 N more columns: a
  traction (kPa, 3 components) on the mesh's free outer boundary in its N smoothest
  distributions (walls.boundary_basis), terms ("outer", "mode{k} x|y|z"): motion driven from
  outside the mesh.  Other load models refuse it (settings).
- TractionLoads (`loads` traction): a traction field t (kPa, 3 components) on the loaded
  organs' walls, P1 over their nodes, F = (M x I3) t with the walls' mass matrix M, and a
  smoothness prior gamma/2 times the integral of |grad_s t|^2 over the walls
  (`traction_smoothing`): loads that follow any wall shape, spread over it like a pressure.

A load model's parameters are entries of x (see ParameterSpace): NodalLoads' and
TractionLoads' on the rank that owns the node, PressureLoads' on rank 0.  Each model writes F
into a dof Vec (apply), takes a dof Vec r back to dPhi/dc = B^T r (gradient), and gives the
columns of B (column, for the seed's Jacobian route and the Gauss-Newton matrix): what each
method must return is taoreg.inverse.interfaces.LoadModel's.  The walls' matrices are built
on rank 0 in the mesh's numbering (taoreg.inverse.walls) and distributed here.

LOAD_MODELS maps each value of the `loads` setting to its model's factory,
factory(comm, settings, mesh, roles, nodes, lm, force_mask) -> the load model, collective:
settings the RegistrationSettings, roles the Roles, mesh and nodes (the fixed nodes, the
organs' surface nodes and the force mask in the mesh's numbering, setup.surface_roles)
on rank 0, lm the LocalMesh (taoreg.mesh.distribute), force_mask (bool per node,
distributed numbering) on every rank.  A new load model is a module with its class and
factory, and an entry there.  Collective unless said.
"""
import numpy as np
from scipy import sparse

from ..errors import InputError
from ..parallel import on_root
from .walls import OUTER, boundary_basis, outer_surface, pressure_basis, traction_matrices



class NodalLoads:
    """The seed's loads: a force (3 components, mN) at each force node, on the node's rank."""

    kind = "nodal"
    unit = "mN"
    small = False  # too many parameters for a dense Gauss-Newton matrix
    per_node = True  # its parameters are values at nodes (checkpoints keep them by node)

    def __init__(self, lm, force_nodes):
        """force_nodes: sorted global node numbers (distributed numbering) bearing forces."""
        self.comm, self.lm = lm.comm, lm
        own = (force_nodes >= lm.lo) & (force_nodes < lm.hi)
        self.force_local = force_nodes[own] - lm.lo  # owned-node indices of this rank's force nodes
        self.n_nodes = len(force_nodes)
        self.n_params = 3 * self.n_nodes
        self.n_local = 3 * len(self.force_local)

    def forces_owned(self, c):
        """(n_force_local, 3) nodal forces (mN) of this rank's force nodes, from its entries c."""
        return np.asarray(c).reshape(-1, 3)

    def apply(self, c, f):
        """Write the nodal forces of the entries c (in mN) into the dof Vec f (zero elsewhere)."""
        f.set(0.0)
        f.getArray().reshape(-1, 3)[self.force_local] = self.forces_owned(c)
        return f

    def squared_norm(self, c, f):
        """sum_v |F_v|^2 (collective)."""
        F = self.forces_owned(c)
        return self.comm.allreduce(float(np.sum(F * F)))

    def gradient(self, r, u=None, half_beta=0.0, alpha=0.0, c=None):
        """dPhi/dc (this rank's entries, per mN) from the adjoint r: B^T (r + half_beta u +
        alpha F), with the energy penalty's part (u) and the force penalty's (F)."""
        d = r.getArray(readonly=True).reshape(-1, 3)[self.force_local]
        if half_beta:
            d = d + half_beta * u.getArray(readonly=True).reshape(-1, 3)[self.force_local]
        if alpha:
            d = d + alpha * self.forces_owned(c)
        return d.ravel()

    def columns(self, rhs):
        """The columns of B in the global order of x's load entries: yields after writing each
        into rhs (collective: every rank steps through all of them)."""
        lm = self.lm
        for node in np.concatenate(self.comm.allgather(self.force_local + lm.lo)):
            for i in range(3):
                rhs.set(0.0)
                if lm.lo <= node < lm.hi:
                    rhs.getArray()[3 * (node - lm.lo) + i] = 1.0
                yield

    def entries_of(self, reaction):
        """The entries (mN) that best represent nodal forces given as a dof Vec: those at the
        force nodes (the seed's initial guess takes the reactions there)."""
        return reaction.getArray(readonly=True).reshape(-1, 3)[self.force_local].ravel().copy()

    def describe(self, names):
        return f"{self.n_nodes} force nodes ({self.n_params} force parameters"

    def prior(self, c):
        """The load model's own penalty on its parameters (none here)."""
        return 0.0

    def prior_gradient(self, c):
        return 0.0


class PressureLoads:
    """A pressure on each loaded organ's wall: per organ the coefficients (kPa) of its
    smoothest distributions over the wall (mode 0: uniform), on rank 0."""

    kind = "pressure"
    unit = "kPa"
    small = True
    per_node = False

    def __init__(self, lm, basis, terms):
        """basis: this rank's rows of B, a sparse (3 n_owned, n_params) matrix (mN per kPa);
        terms: (organ label, term name) of each parameter, the same on every rank (organ
        walls.OUTER for the outer boundary's traction modes, after the organs')."""
        self.comm, self.lm = lm.comm, lm
        self.B = basis
        self.terms = list(terms)
        self.n_params = len(self.terms)
        self.n_local = self.n_params if self.comm.rank == 0 else 0

    def _all(self, c):
        """The parameters (kPa) on every rank, from rank 0's entries."""
        return self.comm.bcast(np.asarray(c, dtype=np.float64) if self.comm.rank == 0 else None, root=0)

    def apply(self, c, f):
        """Write B c (c: rank 0's entries, kPa) into the dof Vec f."""
        f.getArray()[:] = self.B @ self._all(c)
        return f

    def squared_norm(self, c, f):
        """sum_v |F_v|^2 of the forces in f (which apply wrote; collective)."""
        return f.dot(f)

    def gradient(self, r, u=None, half_beta=0.0, alpha=0.0, c=None):
        """dPhi/dc (rank 0's entries, per kPa): B^T (r + half_beta u + alpha F)."""
        v = r.getArray(readonly=True).copy()
        if half_beta:
            v += half_beta * u.getArray(readonly=True)
        if alpha:
            v += alpha * (self.B @ self._all(c))
        g = self.comm.allreduce(self.B.T @ v)
        return g if self.comm.rank == 0 else np.zeros(0)

    def columns(self, rhs):
        """The columns of B, each written into rhs in turn."""
        for j in range(self.n_params):
            rhs.getArray()[:] = self.B[:, j].toarray().ravel()
            yield

    def entries_of(self, reaction):
        """The pressures (kPa) whose loads come closest to the nodal forces of a dof Vec (least
        squares, B^T B c = B^T F; rank 0's entries)."""
        F = reaction.getArray(readonly=True)
        BtF = self.comm.allreduce(self.B.T @ F)
        c = np.linalg.lstsq(self.gram(), BtF, rcond=None)[0]
        return c if self.comm.rank == 0 else np.zeros(0)

    def restricted(self, columns):
        """The model of these columns of B only (indices into terms, in order): the walls and
        modes a load selection keeps."""
        columns = list(columns)
        return PressureLoads(self.lm, self.B[:, columns], [self.terms[j] for j in columns])

    def gram(self):
        """B^T B (n_params, n_params) on every rank: the force penalty's Hessian in c."""
        return self.comm.allreduce((self.B.T @ self.B).toarray())

    def prior(self, c):
        return 0.0

    def prior_gradient(self, c):
        return 0.0

    def describe(self, names):
        organs = sorted({o for o, _ in self.terms if o != OUTER})
        outer = sum(o == OUTER for o, _ in self.terms)
        per = {o: sum(1 for t, _ in self.terms if t == o) for o in organs}
        each = (f"{per[organs[0]]} term(s) each" if len(set(per.values())) == 1 else
                ", ".join(f"{per[o]}" for o in organs) + " terms") if organs else "no wall"
        return (f"pressure on {', '.join(str(names.get(o, o)) for o in organs) or 'no organ'} ({each}, "
                + (f"a traction on the outer boundary in {outer // 3} mode(s), " if outer else "")
                + f"{self.n_params} load parameters")


class TractionLoads(NodalLoads):
    """A traction field t (kPa, 3 components) on the loaded organs' walls in the walls' P1
    basis, its values at the wall nodes on the nodes' ranks:

        F = (M x I3) t,    prior(t) = gamma/2 sum_d t_d^T L t_d

    with M the walls' P1 mass matrix (consistent loads: F_i = integral of t phi_i) and L
    their Laplace-Beltrami stiffness (the prior is gamma/2 times the integral of |grad_s t|^2
    over the walls: it prefers smooth tractions, gamma = `traction_smoothing`)."""

    kind = "traction"
    unit = "kPa"

    def __init__(self, lm, nodes, B, P, smoothing):
        """nodes: sorted global node numbers (distributed numbering) of the traction's nodes;
        B, P: PETSc matrices of M x I3 (dofs x parameters) and L x I3 (parameters x
        parameters) in those numberings."""
        super().__init__(lm, nodes)
        self.Bmat, self.P, self.gamma = B, P, float(smoothing)
        self._c, self._g = B.createVecRight(), B.createVecRight()
        lumped = B.createVecLeft()  # M's row sums: the wall area around each node
        self._c.set(1.0)
        B.mult(self._c, lumped)
        self._area = lumped.getArray(readonly=True).reshape(-1, 3)[self.force_local].ravel().copy()
        lumped.destroy()

    def _param_vec(self, c):
        self._c.getArray()[:] = np.asarray(c).ravel()
        return self._c

    def apply(self, c, f):
        self.Bmat.mult(self._param_vec(c), f)
        return f

    def squared_norm(self, c, f):
        return f.dot(f)

    def gradient(self, r, u=None, half_beta=0.0, alpha=0.0, c=None):
        """dPhi/dc (this rank's entries, per kPa): B^T (r + half_beta u + alpha F)."""
        v = r.copy()
        if half_beta:
            v.axpy(half_beta, u)
        if alpha:
            F = v.duplicate()
            self.apply(c, F)
            v.axpy(alpha, F)
            F.destroy()
        self.Bmat.multTranspose(v, self._g)
        v.destroy()
        return self._g.getArray(readonly=True).copy()

    def prior(self, c):
        if not self.gamma:
            return 0.0
        cv = self._param_vec(c)
        self.P.mult(cv, self._g)
        return 0.5 * self.gamma * cv.dot(self._g)

    def prior_gradient(self, c):
        if not self.gamma:
            return 0.0
        self.P.mult(self._param_vec(c), self._g)
        return self.gamma * self._g.getArray(readonly=True).copy()

    def columns(self, rhs):
        for j in range(self.n_params):
            self.Bmat.getColumnVector(j, rhs)
            yield

    def entries_of(self, reaction):
        """The tractions (kPa) of nodal forces given as a dof Vec: each force over its node's
        share of the wall area (the lumped mass)."""
        F = reaction.getArray(readonly=True).reshape(-1, 3)[self.force_local].ravel()
        return F / np.maximum(self._area, 1e-300)

    def describe(self, names):
        return f"traction on {self.n_nodes} wall nodes ({self.n_params} load parameters"

    def destroy(self):
        for o in (self.Bmat, self.P, self._c, self._g):
            o.destroy()


def distributed_traction(comm, lm, nodes, M, L, smoothing):
    """The TractionLoads of rank 0's traction_matrices, as PETSc matrices in the distributed
    numbering (collective)."""
    from petsc4py import PETSc

    if comm.rank == 0:
        inv = np.empty(len(lm.new2old), dtype=np.int64)
        inv[lm.new2old] = np.arange(len(lm.new2old))
        new_nodes = inv[nodes]
        order = np.argsort(new_nodes)
        pos = np.empty(len(order), dtype=np.int64)
        pos[order] = np.arange(len(order))  # parameter block of each traction node
        dof = (3 * inv[:, None] + np.arange(3)).ravel()  # file dof -> distributed dof
        par = (3 * pos[:, None] + np.arange(3)).ravel()
        payload = (np.sort(new_nodes), sparse.coo_matrix(M), sparse.coo_matrix(L), dof, par)
    else:
        payload = None
    new_nodes, Mc, Lc, dof, par = comm.bcast(payload, root=0)
    loads_nodes = new_nodes
    own = (new_nodes >= lm.lo) & (new_nodes < lm.hi)
    n_par_local = 3 * int(own.sum())
    n_dof_local = 3 * lm.n_owned

    def mat(rows_map, cols_map, A, row_sizes):
        m = PETSc.Mat().createAIJ((row_sizes, (n_par_local, PETSc.DECIDE)), nnz=(40, 40), comm=comm_petsc)
        m.setOption(PETSc.Mat.Option.NEW_NONZERO_ALLOCATION_ERR, False)
        r, c = rows_map[A.row], cols_map[A.col]
        lo, hi = m.getOwnershipRange()
        sel = (r >= lo) & (r < hi)  # every rank has all entries: it sets its own rows
        for i, j, v in zip(r[sel], c[sel], A.data[sel]):
            m.setValue(int(i), int(j), float(v), addv=True)
        m.assemble()
        return m

    comm_petsc = PETSc.COMM_WORLD
    B = mat(dof, par, Mc, (n_dof_local, PETSc.DECIDE))
    P = mat(par, par, Lc, (n_par_local, PETSc.DECIDE))
    return TractionLoads(lm, loads_nodes, B, P, smoothing)


def distributed_basis(comm, basis, lm):
    """Each rank's rows of B (3 n_owned, n_params) in the distributed numbering, from the
    file-order B on rank 0."""
    parts = None
    if comm.rank == 0:
        n = basis.shape[0] // 3
        order = (3 * lm.new2old[:, None] + np.arange(3)).ravel()  # new dof -> file dof
        B = basis[order]
        parts = [B[3 * lm.starts[p]:3 * lm.starts[p + 1]] for p in range(comm.size)]
        assert B.shape[0] == 3 * n
    return comm.scatter(parts, root=0)


def nodal_loads(comm, settings, mesh, roles, nodes, lm, force_mask):
    """The seed's NodalLoads: a force at every force node."""
    return NodalLoads(lm, np.flatnonzero(force_mask))


def pressure_loads(comm, settings, mesh, roles, nodes, lm, force_mask):
    """PressureLoads on each loaded organ's wall, `pressure_modes` terms each, and with
    `boundary_modes` a traction on the outer boundary in that many modes (3 terms each)."""
    def basis_terms():
        B, terms = pressure_basis(mesh, roles.force, roles.organs, ~nodes["force_mask"], settings.pressure_modes)
        if settings.boundary_modes:
            faces = outer_surface(mesh, settings.model.fixed_labels)
            if not len(faces):
                raise InputError("`boundary_modes`: the mesh has no free outer boundary (it is all fixed)")
            Bo, outer = boundary_basis(mesh, faces, nodes["fixed"], settings.boundary_modes)
            B, terms = sparse.hstack([B, Bo]).tocsr(), terms + outer
        return B, terms

    basis, terms = on_root(comm, basis_terms) or (None, None)
    return PressureLoads(lm, distributed_basis(comm, basis, lm), comm.bcast(terms, root=0))


def traction_loads(comm, settings, mesh, roles, nodes, lm, force_mask):
    """TractionLoads on the loaded organs' walls, smoothed by `traction_smoothing`."""
    # no load where the nodal model has no force: fixed nodes and passive organs' surfaces
    nodes_M_L = on_root(comm, lambda: traction_matrices(mesh, roles.force, roles.organs, ~nodes["force_mask"]))
    return distributed_traction(comm, lm, *(nodes_M_L or (None, None, None)), settings.traction_smoothing)


# the `loads` setting's values (in the order the options list them) and their factories
LOAD_MODELS = {"nodal": nodal_loads, "pressure": pressure_loads, "traction": traction_loads}
LOADS = tuple(LOAD_MODELS)
