"""The forward model: a distributed mesh, K(E), boundary conditions and the solver, wired together.

    K(E, nu) u = F,   K = sum_r E_r K_r(nu_r)   (linear elasticity, P1 tetrahedra, mm, kPa, mN)

Vectors are PETSc Vecs over the dofs in the distributed numbering (node-major, 3 per node);
`scatter_nodal` and `gather_nodal` convert to and from (n, 3) arrays in the order of the
mesh as read, on rank 0.  The mesh and the fixed-node mask are given on rank 0 only; every
method is collective unless it says otherwise.
"""
from dataclasses import dataclass, field

import numpy as np
from petsc4py import PETSc

from ..errors import InputError
from ..labels import check_flag, check_label_list, check_labelmap, check_number, check_regions, region_values
from ..mesh.distribute import distribute
from .galerkin import GalerkinBasis
from .solver import FACTOR_MEMORY_SHARE, ElasticSolver, choose_direct
from .stiffness import Stiffness

PARTITIONS = ("petsc", "rcb")
MATERIALS = ("linear", "neohookean")  # the first is the default (ForwardModel; HyperelasticModel)


@dataclass(frozen=True)
class ModelSettings:
    """The elastic model of a mesh: materials, supports, and how it is distributed and solved.

    E0 and poisson are labelmaps ({None: default, label: value}); E0 is the Young's modulus
    in kPa (in a registration: its initial guess, and the value of the regions not
    estimated).  fixed_labels: regions whose nodes do not move (bone); fix_outer_boundary:
    the nodes of the mesh's outer boundary do not move either.  partition: how nodes are
    split over ranks ("petsc": PETSc's MatPartitioning, "rcb": recursive coordinate
    bisection).  K is solved with a Cholesky factor when its predicted memory is at most
    factor_memory_share of the machine's RAM, with CG + GAMG beyond (solver.choose_direct);
    direct_max_tets, when given, decides by the number of tetrahedra instead.  material: "linear" (K(E) u = F) or
    "neohookean" (finite strain, taoreg.fem.hyperelastic).
    """

    E0: dict = field(default_factory=lambda: {None: 10.0})
    poisson: dict = field(default_factory=lambda: {None: 0.45})
    fixed_labels: tuple = ()
    fix_outer_boundary: bool = False
    partition: str = PARTITIONS[0]
    direct_max_tets: int = None
    factor_memory_share: float = FACTOR_MEMORY_SHARE
    material: str = MATERIALS[0]

    def __post_init__(self):
        set_ = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731 (frozen)
        if self.material not in MATERIALS:
            raise InputError(f"`material` must be one of {', '.join(MATERIALS)} (got {self.material!r})",
                             collective=True)
        if self.partition not in PARTITIONS:
            raise InputError(f"`partition` must be one of {', '.join(PARTITIONS)} (got {self.partition!r})",
                             collective=True)
        set_("E0", check_labelmap(self.E0, "E0", low=0.0, low_open=True))
        set_("poisson", check_labelmap(self.poisson, "poisson", low=-1.0, high=0.5, low_open=True, high_open=True))
        set_("fixed_labels", check_label_list(self.fixed_labels, "fixed_labels"))
        set_("fix_outer_boundary", check_flag(self.fix_outer_boundary, "fix_outer_boundary"))
        set_("direct_max_tets", check_number(self.direct_max_tets, "direct_max_tets", low=0, integer=True, none=True))
        set_("factor_memory_share", check_number(self.factor_memory_share, "factor_memory_share", low=0.0, high=1.0,
                                                 low_open=True))

    def check_regions(self, regions, source, names=None):
        """Refuse a label of E0, poisson or fixed_labels that is not one of the regions of the
        mesh `source` (rank 0): its value would be ignored."""
        check_regions(regions, [("E0", self.E0), ("poisson", self.poisson), ("fixed_labels", self.fixed_labels)],
                      source, names)


class ForwardModel:
    """The elastic model of a distributed mesh: K(E) as a PETSc Mat, its solver, and the
    conversions between nodal arrays in file order (rank 0) and distributed dof Vecs (the
    interface the inverse problem uses: model.ElasticModel)."""

    nonlinear = False  # the state is linear in the loads (K(E) u = F)

    def __init__(self, comm, mesh, fixed, poisson, partition=ModelSettings.partition,
                 direct_max_tets=ModelSettings.direct_max_tets, variable_poisson=(),
                 factor_memory_share=ModelSettings.factor_memory_share):
        """Collective.  mesh and fixed (bool per node, file order) are given on rank 0 only;
        poisson: a labelmap of Poisson ratios; variable_poisson: the labels whose Poisson
        ratio may change (set_moduli).  K is factored when the factor fits factor_memory_share
        of the RAM, or up to direct_max_tets tetrahedra when that is given, and solved by CG +
        GAMG otherwise (solver.choose_direct); solver_choice says which and why."""
        self.comm = comm
        self.mesh = mesh  # rank 0 only
        self.lm = distribute(comm, mesh, partition)
        self.labels = self.lm.labels
        self.poisson = region_values(self.labels, poisson, "poisson", -1.0, 0.5)
        fixed_new = comm.bcast(self.lm.to_new(fixed) if comm.rank == 0 else None, root=0)
        self.fixed = fixed_new
        split = [int(np.searchsorted(self.labels, l)) for l in variable_poisson]
        self.stiffness = Stiffness(self.lm, self.poisson, fixed_new, split=split)
        self.direct, self.solver_choice = choose_direct(comm, 3 * self.lm.n_nodes, factor_memory_share,
                                                        direct_max_tets, self.lm.n_elements)
        self.solver = ElasticSolver(self.stiffness.mat, self.lm.owned_coords, direct=self.direct)
        self.K = self.stiffness.mat
        self.galerkin = None  # a GalerkinBasis once reduce() made one
        self.reduced_last = False
        self.refresh_pending = False  # refresh() asked for while checked: done at the next solve of K

    def reduce(self):
        """Make the Galerkin basis (fem.galerkin): from now on every solve's solution is added
        to it, and while its `active` is set, solve() solves the Galerkin model instead."""
        if self.galerkin is None:
            self.galerkin = GalerkinBasis(self.stiffness, self.comm)
        return self.galerkin

    @property
    def E(self):
        return self.stiffness.E

    @property
    def nu(self):
        return self.stiffness.nu

    def set_E(self, E):
        """E: one Young's modulus (kPa) per label in self.labels."""
        return self.set_moduli(E)

    def set_moduli(self, E, nu=None):
        """E (kPa) and nu (None: unchanged), one entry per label in self.labels."""
        return self.stiffness.set_moduli(E, nu)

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
        """K(E) u = f with the fixed dofs of f taken as zero.  While the Galerkin basis is
        `active`, its solution instead (0 iterations): always, or with `checked` set only
        where its residual passes galerkin.CHECK_RTOL (the full solve otherwise).  A full
        solve's solution joins the basis when there is one; `reduced_last` says whether the
        last solve was the Galerkin one."""
        self.zero_fixed(f)
        g = self.galerkin
        if g is not None and g.active:
            g.solve(f, u, self.stiffness.E)
            if not g.checked or g.passes(self.K, f, u, what):
                self.reduced_last = True
                return 0
        self.reduced_last = False
        if self.refresh_pending:  # a checked batch's first solve of K (refresh)
            self.refresh_pending = False
            self.solver.refresh(self.stiffness.coefficients)
        its = self.solver.solve(f, u, what, coefficients=self.stiffness.coefficients)
        if g is not None:
            g.add(u)
        return its

    solve_linear = solve  # the linear model's state (HyperelasticModel keeps K for it)

    def refresh(self):
        """Before a batch of solves with one K: refactor a lagged factor for it (solver.refresh).
        While the Galerkin basis is active, nothing; with `checked`, at the batch's first solve
        of K (refresh_pending), if any: a batch whose solutions the basis holds needs no
        factor."""
        if self.galerkin is not None and self.galerkin.active:
            self.refresh_pending = self.galerkin.checked
            return False
        return self.solver.refresh(self.stiffness.coefficients)

    def derivative_products(self, lam, u, entries):
        """[lam^T (dK/dtheta) u] for the material entries (r, "E") or (r, "nu"): what the
        adjoint gradient needs, dR/dtheta of the residual R = K u - f."""
        return self.stiffness.derivative_products(lam, u, entries)

    def derivative_apply(self, entry, u, out):
        """out = (dK/dtheta) u for one material entry."""
        return self.stiffness.derivative_apply(entry, u, out)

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
            self.prescribed_iterations = solver.solve(b, u, "with prescribed displacements")
            local = rows - 3 * lm.lo  # the lifted rows solve diag u = diag d: d itself, not its rounding
            u.getArray()[local] = x.getArray(readonly=True)[local]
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
        if self.galerkin is not None:
            self.galerkin.destroy()
        self.solver.destroy()
        self.stiffness.destroy()
