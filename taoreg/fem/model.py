"""The elastic model as the inverse problem sees it, written down, and the factory that makes one.

ElasticModel is what taoreg.inverse (the problem, its initial guess, the optimizer, the
registration's set-up, result and checkpoints) and simulation.simulate use of a model, as
hIPPYlib's PDEProblem is for its inverse problems: the state equation R(u; theta) = 0
(K(E, nu) u = f for the linear material, f_int(u) - f = 0 for the neo-Hookean one), its
linear solves (state, adjoint, sensitivity) and its derivatives in the material parameters
theta, and the conversions between nodal arrays in the mesh's order and distributed Vecs.
NonlinearElasticModel adds what is read only when `nonlinear` is True.  The two models,
forward.ForwardModel (linear) and hyperelastic.HyperelasticModel (neo-Hookean), conform
(tests/fem/test_model_protocol.py); make_model chooses between them (ModelSettings.material).

Conventions of every member:

- a Vec is a PETSc Vec over the dofs in the distributed numbering of `lm`: node-major, 3
  dofs (x, y, z) per node, rank p owning the dofs of the nodes lm.starts[p]..lm.starts[p+1]-1
  (3 lm.n_owned entries); a nodal array is (n_nodes, 3) in the order of the mesh as read, on
  rank 0;
- a material entry is (r, "E") for the Young's modulus or (r, "nu") for the Poisson ratio of
  region r, an index into `labels`; a per-label array has one entry per label, in that order;
- units: mm (displacements), mN (forces), kPa (E);
- every method is collective (all ranks of `comm` call it, in the same order) unless its
  docstring says otherwise; what a method returns is the same on every rank unless it says
  "rank 0".
"""
from typing import Protocol, runtime_checkable

from .forward import ForwardModel
from .hyperelastic import HyperelasticModel


@runtime_checkable
class ElasticModel(Protocol):
    """The elastic model of a distributed mesh: what the inverse problem needs of it.

    Attributes (the same on every rank unless said): comm, the mpi4py communicator of the
    model's ranks; lm, this rank's part of the distributed mesh (mesh.distribute.LocalMesh:
    the node numbering of the Vecs, the local elements); labels, the sorted region labels
    (n_labels,) int; poisson, the Poisson ratio of each label (n_labels,) as given; fixed,
    whether each node is fixed (n_nodes,) bool in the distributed numbering (its dofs are
    held at zero); nonlinear, whether the state is nonlinear in the loads (then
    NonlinearElasticModel's members exist, and a solve may raise NoEquilibrium); K, the linear
    stiffness K(E, nu) (PETSc Mat, 3 n_nodes square, the distributed numbering; a fixed dof's
    row and column are zero but for the diagonal); solver, the fem.solver.ElasticSolver of
    the state's systems (its ksp, lag(on, max_its), and the counts iterations, solves,
    seconds, rebuilds, setup_seconds); solver_choice, why that solver (str).
    """

    comm: object
    lm: object
    labels: object
    poisson: object
    fixed: object
    nonlinear: bool
    K: object
    solver: object
    solver_choice: str

    @property
    def nu(self):
        """The current Poisson ratio of each label, (n_labels,) float64, on every rank (not collective)."""

    def vec(self):
        """A new Vec over the dofs, zero (the caller destroys it)."""

    def set_E(self, E):
        """set_moduli(E): the Young's moduli E (kPa), one per label, the Poisson ratios
        unchanged.  Returns whether the model changed (bool)."""

    def set_moduli(self, E, nu=None):
        """E (kPa) and nu (None: unchanged), (n_labels,) each, given alike on every rank.
        Returns whether the model changed (bool; False: the same moduli, the preconditioner
        kept).  A model may refuse (InputError) a nu it cannot change."""

    def scatter_nodal(self, values, out=None):
        """values (n_nodes, 3) float in the mesh's node order, on rank 0 (ignored elsewhere)
        -> the Vec over the dofs: out, or a new Vec when out is None.  Returns the Vec."""

    def gather_nodal(self, vec):
        """A Vec over the dofs -> (n_nodes, 3) float64 array in the mesh's node order on rank 0;
        None on the other ranks."""

    def gather_cells(self, values):
        """values (len(lm.tets),): one value per local element, in lm's order -> an array
        (n_elements,) of their dtype in the mesh's element order on rank 0; None elsewhere."""

    def solve(self, f, u, what="forward"):
        """u := the solution of the model's system for the right-hand side f (Vecs); the
        fixed dofs of f are zeroed in place.  what: "forward", the state of the loads f (mm
        for f in mN; a nonlinear model: its equilibrium, from the last converged state),
        "adjoint" or "sensitivity": a linear solve with the state's tangent (K for the linear
        model, symmetric: K^T lam = f).  Returns the iterations it took (int: Krylov ones; a
        nonlinear forward solve, Newton ones).  Raises SolverError when the solve diverges,
        NoEquilibrium when a nonlinear model reaches no equilibrium (u is then undefined)."""

    def solve_linear(self, f, u, what="linear"):
        """u := K(E) u = f (Vecs; the linear model's state, the tangent at rest of a nonlinear
        one), the fixed dofs of f zeroed in place; what names the solve in messages.
        Returns the Krylov iterations (int); SolverError when it diverges."""

    def refresh(self):
        """Before a batch of adjoint or sensitivity solves at the current state: rebuild a
        lagged factor or an outdated tangent for it.  Its return value is not to be used."""

    def derivative_products(self, lam, u, entries):
        """[lam^T dR/dtheta(u) for theta in entries] of the residual R(u; theta) (K u - f for
        the linear model: lam^T (dK/dtheta) u), lam and u Vecs: a float64 array
        (len(entries),), the same on every rank (mN per kPa times lam's unit for an E entry).
        A model may refuse (InputError) an entry it has no derivative for."""

    def derivative_apply(self, entry, u, out):
        """out := dR/dtheta(u) for one material entry (a Vec over the dofs; mN per kPa for an
        E entry, (dK/dtheta) u for the linear model).  Its return value is not to be used."""

    def solve_prescribed(self, nodes, d, f, u, prefix="prescribed_"):
        """u := the solution of K u = f (the linear stiffness, also for a nonlinear model) with
        u = d at the dofs of `nodes` (bool per node, the distributed numbering, every rank) and
        0 at the fixed ones; d, f, u Vecs.  Returns the reaction forces K u - f (a new Vec, mN,
        non-zero only at the prescribed dofs; the caller destroys it).  prefix: the options'
        of its own solver (-prescribed_ksp_type, ...)."""

    def destroy(self):
        """Free the model's PETSc objects."""


@runtime_checkable
class NonlinearElasticModel(ElasticModel, Protocol):
    """An ElasticModel whose state is nonlinear in the loads (nonlinear is True): also the
    last converged state and the Newton iterations so far.

    Attributes: state, the last converged state (a Vec over the dofs, mm; the model's own:
    copy it, do not write into it); newton_iterations, the Newton iterations of all the
    forward solves so far (int, every rank)."""

    state: object
    newton_iterations: int


def make_model(comm, mesh, fixed, settings, variable_poisson=()):
    """The forward model of settings.material (collective; mesh and fixed on rank 0)."""
    if settings.material == "neohookean":
        cls = HyperelasticModel
    else:
        cls = ForwardModel
    return cls(comm, mesh, fixed, settings.poisson, settings.partition, settings.direct_max_tets,
               variable_poisson=variable_poisson, factor_memory_share=settings.factor_memory_share)
