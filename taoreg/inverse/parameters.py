"""The optimization parameters x = [the material entries; the load parameters].

The material entries are E of the estimated regions, then the Poisson ratios of the regions
whose nu is estimated (`materials`: (region index, "E" or "nu") each; n_E counts them all).
x is a distributed PETSc Vec in scaled units, so that the optimizer sees material and load
gradients of comparable size (the seed notes that E otherwise converges very slowly):

    x_E = E / E0            (one entry per estimated region, on rank 0)
    x_nu = nu / nu0         (one entry per region whose nu is estimated, on rank 0)
    x_c = c / load_scale    (c: the load model's parameters, taoreg.inverse.loads: forces in
                             mN on the rank owning their node, or pressures in kPa on rank 0)

With x_E = E/E0 a unit step changes the displacement by about its own size (u ~ 1/E), and
load_scale is the RMS of the initial guess's load parameters, so that a unit step in every
load entry does the same.  Index sets select the material entries (is_E) and the load
entries (is_F): the alternating scheme optimizes over one of them at a time.  A material
entry can be held at its initial value (hold: bounds [1, 1], the refit of an undetermined
modulus, taoreg.inverse.determined), so that a TAO restart optimizes the others alone.
"""
import numpy as np
from petsc4py import PETSc


class ParameterSpace:
    """The scaled optimization variables x of a registration, their bounds, index sets and
    conversions to E per label and loads (and of gradients back to x)."""

    def __init__(self, lm, labels, E0, estimate, E_min, E_max, loads, load_scale=1.0, nu0=None,
                 estimate_nu=(), nu_min=0.0, nu_max=0.49):
        """labels: all region labels; E0, E_min, E_max: arrays over labels; estimate: labels whose E
        is estimated; loads: the load model (NodalLoads or PressureLoads); nu0: the Poisson
        ratio per label (the model's); estimate_nu: labels whose nu is estimated, within
        [nu_min, nu_max]."""
        self.comm = lm.comm
        self.labels = np.asarray(labels)
        self.E0 = np.asarray(E0, dtype=float)
        self.E_min, self.E_max = np.asarray(E_min, dtype=float), np.asarray(E_max, dtype=float)
        self.est = np.searchsorted(self.labels, sorted(estimate))  # indices into labels
        self.est_nu = np.searchsorted(self.labels, sorted(estimate_nu)).astype(int)
        self.nu0 = np.full(len(self.labels), np.nan) if nu0 is None else np.asarray(nu0, dtype=float)
        self.nu_min, self.nu_max = float(nu_min), float(nu_max)
        self.materials = [(int(r), "E") for r in self.est] + [(int(r), "nu") for r in self.est_nu]
        # x's material entry k is material_scale[k] times the modulus or ratio
        self.material_scale = np.concatenate([self.E0[self.est], self.nu0[self.est_nu]])
        self.n_E = len(self.materials)
        self.held = {}  # material entry -> why it is held at its initial value (hold)
        self.refits = 0  # how many times entries were held (the refit's rounds)
        self.loads = loads
        self.load_scale = float(load_scale)
        # the load selection's {wall: modes} of this model, and its check by fitting ("fitting",
        # "done"), as the Optimizer's history records them (None: no selection)
        self.load_levels = None
        self.load_check = None
        rank0 = self.comm.rank == 0
        self.n_E_local = self.n_E if rank0 else 0
        nloc = self.n_E_local + loads.n_local
        self.x_template = PETSc.Vec().createMPI((nloc, PETSc.DECIDE), comm=PETSc.COMM_WORLD)
        self.size = self.x_template.getSize()
        lo, hi = self.x_template.getOwnershipRange()
        self.is_E = PETSc.IS().createGeneral(np.arange(lo, lo + self.n_E_local, dtype=PETSc.IntType),
                                             comm=PETSc.COMM_WORLD)
        self.is_F = PETSc.IS().createGeneral(np.arange(lo + self.n_E_local, hi, dtype=PETSc.IntType),
                                             comm=PETSc.COMM_WORLD)

    # the seed's nodal loads: their force nodes and unit, as the rest of the code knows them
    @property
    def force_local(self):
        return self.loads.force_local

    @property
    def n_force_nodes(self):
        return self.loads.n_nodes

    @property
    def force_scale(self):
        return self.load_scale

    @force_scale.setter
    def force_scale(self, value):
        self.load_scale = value

    # ---------------------------------------------------------------- vectors
    def vec(self):
        v = self.x_template.duplicate()
        v.set(0.0)
        return v

    def initial(self, load0=None):
        """x with E = E0, nu = nu0 and the load parameters load0 (this rank's entries, physical
        units), or zero."""
        x = self.vec()
        a = x.getArray()
        a[:self.n_E_local] = 1.0
        if load0 is not None:
            a[self.n_E_local:] = np.asarray(load0).ravel() / self.load_scale
        return x

    def bounds(self):
        lb, ub = self.vec(), self.vec()
        la, ua = lb.getArray(), ub.getArray()
        la[:], ua[:] = PETSc.NINFINITY, PETSc.INFINITY
        if self.n_E_local:
            k, nu0 = len(self.est), self.nu0[self.est_nu]
            la[:k] = self.E_min[self.est] / self.E0[self.est]
            ua[:k] = self.E_max[self.est] / self.E0[self.est]
            la[k:self.n_E] = self.nu_min / nu0
            ua[k:self.n_E] = self.nu_max / nu0
            for e in self.held:
                la[e] = ua[e] = 1.0
        return lb, ub

    def hold(self, entries, x):
        """Hold the material entries {k: why} at their initial value (E0, nu0) from now on:
        their entries of x set to 1 and their bounds to [1, 1] (collective)."""
        self.held.update({int(k): why for k, why in entries.items()})
        if self.n_E_local:
            a = x.getArray()
            a[list(self.held)] = 1.0

    # ---------------------------------------------------------------- x -> physical
    def _material_entries(self, x):
        xm = x.getArray(readonly=True)[:self.n_E_local].copy() if self.comm.rank == 0 else None
        return self.comm.bcast(xm, root=0)

    def E(self, x):
        """Young's modulus of every label (collective: the material entries live on rank 0)."""
        E = self.E0.copy()
        E[self.est] = self._material_entries(x)[:len(self.est)] * self.E0[self.est]
        return E

    def nu(self, x):
        """The Poisson ratio of every label (collective), or None when none is estimated."""
        if not len(self.est_nu):
            return None
        nu = self.nu0.copy()
        nu[self.est_nu] = self._material_entries(x)[len(self.est):] * self.nu0[self.est_nu]
        return nu

    def material_entries(self, E, nu=None):
        """x's material entries for E and nu over labels (nu None: nu0)."""
        nu = self.nu0 if nu is None else np.asarray(nu, dtype=float)
        return np.concatenate([np.asarray(E)[self.est] / self.E0[self.est], nu[self.est_nu] / self.nu0[self.est_nu]])

    def load_values(self, x):
        """This rank's load parameters in their unit (mN or kPa)."""
        return x.getArray(readonly=True)[self.n_E_local:] * self.load_scale

    def forces_owned(self, x):
        """(n_force_local, 3) nodal forces (mN) of this rank's force nodes (nodal loads)."""
        return self.loads.forces_owned(self.load_values(x))

    def force_vector(self, x, f):
        """Write the nodal forces of x into the dof Vec f (collective)."""
        return self.loads.apply(self.load_values(x), f)

    # ---------------------------------------------------------------- gradients
    def gradient(self, g, dPhi_dE, dPhi_dc):
        """Assemble dPhi/dx from dPhi/dE (over the material entries, E and nu) and dPhi/dc
        (this rank's load entries, per unit of the load parameters)."""
        a = g.getArray()
        if self.n_E_local:
            a[:self.n_E] = dPhi_dE * self.material_scale
        a[self.n_E_local:] = np.asarray(dPhi_dc).ravel() * self.load_scale
        return g

    def destroy(self):
        for o in (self.x_template, self.is_E, self.is_F):
            o.destroy()
        getattr(self.loads, "destroy", lambda: None)()


def cut_entries(H, entries):
    """H with the rows and columns of `entries` (indices) cut from the others, their diagonal
    kept (1 where it is not positive): H^-1 then steps the other entries as their own block
    alone would, and each cut entry by its own gradient over its diagonal."""
    entries = list(entries)
    if not entries:
        return H
    H = np.array(H, dtype=float)
    for k in entries:
        d = H[k, k]
        H[k, :] = H[:, k] = 0.0
        H[k, k] = d if d > 0 else 1.0
    return H
