"""The interfaces of the inverse problem's parts, written down: what a data term and a load
model must provide, as hIPPYlib's Misfit and PDEProblem say what theirs must.

- DataTerm: a term of Phi_data(u) (mm^2): the surface term (misfit.SurfaceMisfit, also a
  SurfaceTerm), the image term (image.ImageMisfit), the landmark pairs (pairs.LandmarkPairs).
  misfit.DataMisfit sums them and RegistrationProblem (problem.py) calls the sum.
- LoadModel: F = B c, the loads as functions of their parameters c (loads.NodalLoads,
  PressureLoads, TractionLoads), which ParameterSpace places in x and RegistrationProblem
  applies and differentiates; a PerNodeLoads has its parameters at nodes, a SmallLoads few
  enough for dense matrices over them.
- LoadModelFactory, DataTermFactory: how setup.build makes them.

Adding a load model is one new module plus one entry: the module holds its class (a
LoadModel) and its factory (a LoadModelFactory), and the entry maps the new value of the
`loads` setting to that factory in loads.LOAD_MODELS (the setting's choices are its keys).
Adding a data term is one new module plus one entry as well: its class (a DataTerm) and its
factory (a DataTermFactory), and an entry in dataterms.DATA_TERMS keyed by the keyword of
register_mesh that gives its data (a new input of register_mesh and build, passed on to
setup.data_terms).

Conventions: a dof Vec is a PETSc Vec of the forward model's layout (ForwardModel.vec()):
the distributed node numbering (taoreg.mesh.distribute.LocalMesh), each rank owning a
contiguous block of nodes, 3 entries per owned node, x, y, z interleaved (entry 3 (node -
lo) + d); displacements u in mm (the mesh's frame), forces F in mN.  Moduli in kPa,
pressures and tractions in kPa, Phi in mm^2.  "Collective": every rank must call it
together (it communicates), and a value it returns is the same on every rank unless said;
"local": no communication, this rank's part.
"""
from typing import Protocol, runtime_checkable

__all__ = ["DataTerm", "SurfaceTerm", "DataTermFactory", "LoadModel", "PerNodeLoads", "SmallLoads",
           "LoadModelFactory"]


@runtime_checkable
class DataTerm(Protocol):
    """A term Phi_t(u) of the data misfit, in mm^2, with its derivative and Gauss-Newton part.

    name: str, the term's key in the summary's objective_terms ("surface", "image",
    "landmark_pairs"); value: float, Phi_t of the last evaluation (mm^2, every rank), None
    before the first.
    """

    name: str
    value: float

    def __call__(self, u, grad=None):
        """Phi_t at the displacement u (a dof Vec, mm): a float in mm^2, the same on every
        rank, also kept in `value`.  With grad (a dof Vec), dPhi_t/du (mm^2 per mm) is added
        into grad; the surface term, which DataMisfit calls first, writes grad instead
        (zeroed, then its own).  Collective."""

    def gauss_newton(self, u, directions):
        """The Gauss-Newton part of Phi_t's second derivative at u along the k dof Vecs
        `directions` (du/dx_a, mm per unit of x_a): a symmetric positive semi-definite
        ndarray (k, k), G[a, b] in mm^2 per unit of x_a and of x_b, the same on every rank
        (the terms of the residuals' first derivatives only; zeros for a term without one,
        the lncc image term).  Collective."""


@runtime_checkable
class SurfaceTerm(DataTerm, Protocol):
    """The surface term, of which DataMisfit also takes the RMS distances, the sums of the
    last evaluation and the residuals' scores per surface patch (the uncertainty of E).

    last: ndarray (n_organs, 2), per organ in label order (sum_v w_v phi_v^2 in mm^2,
    sum_v w_v) of the last evaluation, over all ranks (every rank); None before the first.
    """

    last: object

    def rms(self, sums=None):
        """{organ label: RMS surface distance (mm)} of `sums` (an array like `last`; None:
        `last`), every organ, 0.0 for one without weight.  Local (the sums are global)."""

    def total_rms(self, sums=None):
        """The RMS surface distance over all organs (mm), a float, of `sums` (None: `last`).
        Local."""

    def patch_scores(self, u, directions, patch_mm):
        """The residuals' scores per surface patch, an ndarray (n_patches, k) the same on
        every rank: S[p, a] = sum_{v in p} w_v phi_v (grad phi_v . a_v) (mm^2 per unit of
        x_a) for the k dof Vecs `directions` at u, the patches being the cells of a grid of
        spacing patch_mm (mm) over each organ's surface nodes.  Collective."""


@runtime_checkable
class DataTermFactory(Protocol):
    """A factory of dataterms.DATA_TERMS, as setup.data_terms calls it (by position)."""

    def __call__(self, comm, settings, mesh, lm, roles, nodes, data, log=print, /):
        """The DataTerm of `data`, collective: comm the MPI communicator; settings the
        RegistrationSettings; mesh (TetMesh), nodes (setup.surface_roles' dict: the fixed
        nodes, the organs' surface nodes and weights, the force mask, in the mesh's
        numbering) and data (the term's input, given) on rank 0, None elsewhere; lm the
        LocalMesh; roles the Roles (every rank); log(text) for its progress line."""


@runtime_checkable
class LoadModel(Protocol):
    """F = B c: the loads (mN at the dofs) as a linear function of the load parameters c
    (B: dofs x n_params), with their penalties' parts.

    c is always this rank's entries of x's load block, in `unit` (x holds c / load_scale):
    an ndarray (n_local,).  kind: str, the model's value of the `loads` setting (its key in
    LOAD_MODELS), kept in checkpoints and summary.json; unit: "mN" or "kPa", of c; small:
    bool, few parameters, so that dense matrices over them are affordable (load phases and
    joint optimizations start from a Gauss-Newton H0, E_uncertainty takes the loads in, the
    discrepancy stop does not apply); such a model is also a SmallLoads; per_node: bool, the
    parameters are 3 per node (x, y, z) at the nodes force_local and checkpoints keep them by
    node (the model is also a PerNodeLoads); otherwise checkpoints keep rank 0's entries;
    n_params: int, the number of parameters over all ranks (every rank); n_local: int, this
    rank's number of them (summing to n_params).  A model holding PETSc objects also has
    destroy() (ParameterSpace.destroy calls it when present).
    """

    kind: str
    unit: str
    small: bool
    per_node: bool
    n_params: int
    n_local: int

    def apply(self, c, f):
        """Write F = B c (mN) into the dof Vec f, all of this rank's entries (zero where no
        load acts), and return f.  Collective."""

    def squared_norm(self, c, f):
        """sum_v |F_v|^2 (mN^2), a float on every rank, of the loads f (the dof Vec
        apply(c, f) wrote).  Collective."""

    def gradient(self, r, u=None, half_beta=0.0, alpha=0.0, c=None):
        """B^T (r + half_beta u + alpha B c): dPhi/dc from the adjoint r (a dof Vec, dPhi/dF
        in mm^2 per mN) with the energy penalty's part (u: the state, a dof Vec, mm) and the
        force penalty's (alpha, c), in mm^2 per unit of c: an ndarray (n_local,), this rank's
        entries.  Collective."""

    def columns(self, rhs):
        """An iterator over the columns of B: it yields n_params times (the values yielded are
        not used), each time after writing the next column (mN per unit of c) into the dof
        Vec rhs, in the global order of x's load entries (rank 0's first).  Collective: every
        rank steps through all of them together."""

    def entries_of(self, reaction):
        """The parameters (unit) whose loads come closest to the nodal forces (mN) of the dof
        Vec `reaction` (the initial guess from reactions): an ndarray (n_local,), this
        rank's entries.  Collective."""

    def prior(self, c):
        """The model's own penalty on its parameters (mm^2, added to Phi), a float on every
        rank; 0.0 for a model without one.  Collective."""

    def prior_gradient(self, c):
        """The prior's derivative in c (mm^2 per unit): an ndarray (n_local,), or the scalar
        0.0 for a model without a prior.  Collective."""

    def describe(self, names):
        """The loads in the run's first log line, a str the same on every rank, e.g. "343
        force nodes (1029 force parameters": it ends inside an open parenthesis, which the
        caller closes after the unit (", unit 1.36 mN)"); names: {label: name}.  Local."""


@runtime_checkable
class PerNodeLoads(LoadModel, Protocol):
    """A load model whose parameters are 3 values (x, y, z) per node (per_node True: nodal
    forces, a traction's nodal values): this rank's entry 3 k + d is component d at node
    force_local[k].

    force_local: ndarray of int (n_force_local,), ascending owned-node indices (node - lo) of
    this rank's parameter nodes, n_local = 3 n_force_local; n_nodes: int, the number of those
    nodes over all ranks (every rank).
    """

    force_local: object
    n_nodes: int

    def forces_owned(self, c):
        """This rank's parameters c as one row per node: an ndarray (n_force_local, 3) in
        `unit` (mN forces, kPa tractions): c reshaped.  Local."""


@runtime_checkable
class SmallLoads(LoadModel, Protocol):
    """A load model of few parameters (small True: pressures), dense matrices over them
    affordable."""

    def gram(self):
        """B^T B, the force penalty's Hessian in c (mN^2 per unit^2): an ndarray (n_params,
        n_params), the same on every rank.  Collective."""


@runtime_checkable
class LoadModelFactory(Protocol):
    """A factory of loads.LOAD_MODELS, as setup.build calls it (by position)."""

    def __call__(self, comm, settings, mesh, roles, nodes, lm, force_mask, /):
        """The LoadModel of the `loads` setting's value, collective: comm the MPI
        communicator; settings the RegistrationSettings; mesh (TetMesh) and nodes
        (setup.surface_roles' dict in the mesh's numbering) on rank 0, None elsewhere;
        roles the Roles; lm the LocalMesh; force_mask: bool per node in the distributed
        numbering, on every rank (the force nodes: the surface nodes of `force_labels` less
        the fixed ones and the passive organs')."""
