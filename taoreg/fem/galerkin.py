"""A Galerkin model of K(E) u = f on the span of the full model's own solutions.

    u ~ V a,   (V^T K(E) V) a = V^T f,   V^T K(E) V = sum_r E_r P_r,   P_r = V^T K_r V

V (dofs x k) is an orthonormal basis (the Euclidean product of dof Vecs) of every solution
the full model has computed: states, adjoints and sensitivities.  K is linear in E
(fem.stiffness), so a new E costs a k x k Cholesky factor and no assembly, and a solve two
products with V.  Because K(E) is symmetric positive definite, the Galerkin solution is the
K-orthogonal projection of the exact one onto span V: it IS the exact solution whenever that
lies in span V.  So at a point x whose state, adjoint and sensitivities (Gauss-Newton
columns) were added, the Galerkin Phi, gradient and Gauss-Newton matrix equal the full
model's exactly (to rounding); elsewhere they are an approximation whose quality the fit
verifies by solving the full model (taoreg.inverse.rounds).

The Poisson ratios are held fixed (K_r does not depend on E; a model estimating nu is not
reduced).  A fixed dof is zero in every solution, so V is zero there and P_r ignores the
Dirichlet diagonal.  Collective: every rank holds its own rows of V and the same P_r.
"""
import numpy as np
from scipy.linalg import cho_factor, cho_solve

__all__ = ["GalerkinBasis", "MAX_VECTORS", "DROP_RTOL", "CHECK_RTOL"]

# At most this many basis vectors (memory: 8 bytes x dofs x this); past it no vector is added
# and the fit goes on with the full model (taoreg.inverse.rounds).
MAX_VECTORS = 400
# A new vector whose part orthogonal to the basis is below this fraction of its norm adds
# nothing the basis does not hold (it is dropped).
DROP_RTOL = 1e-9
# With `checked` set, a Galerkin solution is taken where its residual ||K u - f|| is at most
# this fraction of ||f||, by the kind of solve: a state to nearly the full solve's accuracy
# (Phi and its gradient come from it), a sensitivity (a Gauss-Newton column: the curvature
# model of a Gauss-Newton start and the sd of E) to a relative 1e-3 (on hard 1: the same Phi
# to 1e-9 and E and sd to the digits printed as with 1e-4, in 124 solves instead of 143).
CHECK_RTOL = {"forward": 1e-9, "adjoint": 1e-9, "sensitivity": 1e-3}


class GalerkinBasis:
    """The basis V (this rank's rows), the projections P_r of each region's K_r, and whether
    solves go through it (`active`).

    stiffness: the fem.stiffness.Stiffness of the full model (its derivative_apply gives
    K_r v); comm: the model's communicator.  `size`: the number of vectors k; `solves` counts
    the Galerkin solves."""

    def __init__(self, stiffness, comm, max_vectors=MAX_VECTORS):
        self.stiffness = stiffness
        self.comm = comm
        self.max_vectors = int(max_vectors)
        self.n_regions = len(stiffness.labels)
        # V and P are views of storage grown by doubling (an added vector copies nothing)
        self._Vs = np.zeros((3 * stiffness.lm.n_owned, 0))
        self._Ps = np.zeros((self.n_regions, 0, 0))
        self.size = 0
        self.active = False
        self.checked = False
        self.solves = 0
        self._factor = None  # (E, Cholesky factor of sum_r E_r P_r)
        self._work = None  # two dof Vecs, made by the first add

    @property
    def V(self):
        """The basis, this rank's rows (dofs x k)."""
        return self._Vs[:, :self.size]

    @property
    def P(self):
        """P_r = V^T K_r V per region (n_regions x k x k)."""
        return self._Ps[:, :self.size, :self.size]

    @property
    def full(self):
        """Whether the basis has reached max_vectors (no vector is added any more)."""
        return self.size >= self.max_vectors

    def _dots(self, w):
        return self.comm.allreduce(self.V.T @ w)

    def add(self, vec):
        """Add the dof Vec vec to the basis (its part orthogonal to V, normalized; dropped when
        it is below DROP_RTOL of its norm or the basis is full).  Returns whether it was
        added.  Collective."""
        if self.full:
            return False
        if self._work is None:
            self._work = (vec.duplicate(), vec.duplicate())
        w = vec.getArray(readonly=True).copy()
        norm0 = np.sqrt(self.comm.allreduce(float(w @ w)))
        if norm0 == 0.0:
            return False
        w /= norm0
        for _ in range(2):  # classical Gram-Schmidt, twice (orthogonal to rounding)
            if self.size:
                w -= self.V @ self._dots(w)
        norm = np.sqrt(self.comm.allreduce(float(w @ w)))
        if norm < DROP_RTOL:
            return False
        w /= norm
        self._extend(w)
        return True

    def _extend(self, w):
        """Append the unit vector w (this rank's rows) to V and its row and column to every P_r."""
        k = self.size
        if k == self._Vs.shape[1]:
            cap = min(max(2 * k, 16), self.max_vectors)
            Vs, Ps = np.empty((self._Vs.shape[0], cap)), np.zeros((self.n_regions, cap, cap))
            Vs[:, :k], Ps[:, :k, :k] = self._Vs[:, :k], self._Ps[:, :k, :k]
            self._Vs, self._Ps = Vs, Ps
        self._Vs[:, k] = w
        V, P = self._Vs[:, :k + 1], self._Ps
        work, out = self._work
        work.getArray()[:] = w
        for r in range(self.n_regions):
            self.stiffness.derivative_apply((r, "E"), work, out)  # K_r w
            column = self.comm.allreduce(V.T @ out.getArray(readonly=True))
            P[r, :k + 1, k] = column
            P[r, k, :k + 1] = column
        self.size = k + 1
        self._factor = None

    def solve(self, f, u, E):
        """u := V a with (sum_r E_r P_r) a = V^T f: the Galerkin solution of K(E) u = f (f zero
        at the fixed dofs).  Collective."""
        E = np.asarray(E, dtype=np.float64)
        if self._factor is None or not np.array_equal(self._factor[0], E):
            A = np.tensordot(E, self.P, axes=1)
            self._factor = (E.copy(), cho_factor(A))
        a = cho_solve(self._factor[1], self._dots(f.getArray(readonly=True)))
        u.getArray()[:] = self.V @ a
        self.solves += 1
        return 0

    def passes(self, K, f, u, what):
        """Whether the Galerkin solution u of K u = f has a residual within CHECK_RTOL[what]
        of ||f|| (the fixed dofs left out: zero in u, f and the solution).  Collective."""
        r = self._work[1] if self._work is not None else f.duplicate()
        K.mult(u, r)
        r.axpy(-1.0, f)
        a = r.getArray().reshape(-1, 3)
        a[self.stiffness.fixed_owned] = 0.0
        ok = r.norm() <= CHECK_RTOL.get(what, CHECK_RTOL["forward"]) * f.norm()
        if self._work is None:
            r.destroy()
        return ok

    def destroy(self):
        for v in self._work or ():
            v.destroy()
        self._work = None
