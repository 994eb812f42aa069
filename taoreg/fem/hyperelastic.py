"""Finite strain: the forward model of a compressible neo-Hookean material, total Lagrangian
P1 tetrahedra (the material's stress and tangent per element: neohookean.py).

Equilibrium with dead loads (the load model's nodal forces f, given in the moving anatomy):
    R(u) = f_int(u) - f = 0,    f_int,a = sum_e V_e P_e G_e,a      (G: shape gradients)
the stationary point of the potential energy  Pi(u) = sum_e V_e W(F_e) - f.u  (bounded
below: W grows as |F|^2, the load term only linearly).  Solved by PETSc SNES: Newton with a
backtracking line search on |R| (not on Pi: near the answer Pi's decrease is below its
round-off, and the line search then stalls short of |R| <= 1e-10 |f|; measured, a 2x
slower and less accurate gradient check), the tangent dR/du assembled per element in
parallel and solved by GMRES preconditioned by a factor of the tangent at the last
converged state (-elast_pc_*); SNES's own options are under -hyper_ (-hyper_snes_monitor,
-hyper_snes_max_it).  A Newton solve that stalls (its residual not halved in STALL_ITS
iterations) is stopped, and the equilibrium is approached by continuation from the last
state: f(t) = f_prev + t (f - f_prev), E(t) = E_prev + t (E - E_prev), the step in t halved
on a failure and doubled after an easy solve; a point it does not reach is NoEquilibrium.

R is linear in E_r (mu and lambda are), so dR/dE_r = f_int,r(u) / E_r, the internal forces
of region r at unit modulus: the adjoint gradient is that of the linear model with K_r u
replaced by it and K by the tangent at the converged u (taoreg.inverse.problem).

Units: mm, kPa, mN.  Collective unless said otherwise.
"""
import numpy as np
from mpi4py import MPI
from petsc4py import PETSc

from ..errors import InputError, NoEquilibrium
from . import element
from .element import deformation_gradients
from .forward import ForwardModel
from .neohookean import det_inv, internal_forces, tangent_blocks
from .solver import FACTOR_MEMORY_SHARE, TangentSolver, reason_name

KERNEL_CHUNK = 2000
NEWTON_RTOL = 1e-10  # relative to |R(0)| = |f|: the gradient's Taylor test needs accurate states
NEWTON_MAX_IT = 25
STALL_ITS = 4  # a Newton solve whose residual is not halved in this many iterations has stalled
EASY_ITS = 5  # a continuation step solved in at most this many iterations doubles the next
MIN_LOAD_STEP = 1.0 / 16  # continuation gives up below this step (of the path's length)
# GMRES iterations of a Newton step, at most: past them the step is taken as it is (an
# inexact Newton step) and P refactored for the next, cheaper than hundreds of iterations
# on the factor of a tangent far from the iterate's (measured: 50-173 of them, 0.2 s each
# at 235k tetrahedra)
NEWTON_KSP_MAX_IT = 60
REFACTOR_ITS = 20  # GMRES iterations of a Newton step past which P is refactored at the iterate
KEEP_J = 0.2  # a Newton step may shrink an element's volume ratio J to this fraction, no more


class HyperelasticModel(ForwardModel):
    """The forward model with a neo-Hookean material: solve() of the state is Newton's
    method on R(u) = f_int(u) - f; the adjoint and sensitivity solves use the tangent at the
    last converged state.  K (the linear stiffness, the tangent at u = 0) stays, for the
    linear solves of the initial guess (solve_prescribed).  A model.NonlinearElasticModel."""

    nonlinear = True

    def __init__(self, comm, mesh, fixed, poisson, partition="petsc", direct_max_tets=None, variable_poisson=(),
                 factor_memory_share=FACTOR_MEMORY_SHARE):
        if variable_poisson:
            raise InputError("estimating Poisson ratios (`estimate_poisson`) is not available with the "
                             "neo-Hookean material", collective=True)
        super().__init__(comm, mesh, fixed, poisson, partition, direct_max_tets,
                         factor_memory_share=factor_memory_share)
        lm = self.lm
        self._gl = lm.l2g[lm.tets]
        self._rid = np.searchsorted(self.labels, lm.regions)
        self._G, self._V = element.shape_gradients(lm.coords[lm.tets])
        self._l1, self._m1, _, _ = element.lame_per_E(self.poisson[self._rid])
        # u at the local elements' nodes (owned and ghosts)
        self._local = PETSc.Vec().createSeq(3 * len(lm.l2g), comm=PETSc.COMM_SELF)
        iset = PETSc.IS().createBlock(3, lm.l2g.astype(PETSc.IntType), comm=PETSc.COMM_SELF)
        self._gather = PETSc.Scatter().create(self.K.createVecRight(), iset, self._local, None)
        iset.destroy()
        st = self.stiffness
        n = 3 * lm.n_owned
        T = PETSc.Mat().createAIJ(size=((n, 3 * lm.n_nodes), (n, 3 * lm.n_nodes)), bsize=3,
                                  csr=(st.indptr, st.indices), comm=PETSc.COMM_WORLD)
        T.setOptionsPrefix("elast_")
        T.setOption(PETSc.Mat.Option.NEW_NONZERO_ALLOCATION_ERR, True)
        T.setOption(PETSc.Mat.Option.SYMMETRIC, True)
        self.T = T
        owned = np.flatnonzero(st.fixed_owned)
        self._fixed_rows = (3 * (owned + lm.lo)[:, None] + np.arange(3)).ravel().astype(PETSc.IntType)
        self._fixed_diag = 1.0  # set with E (set_moduli): the scale of K's diagonal
        self.linear_solver = self.solver  # on K: solve_linear
        # the preconditioner's matrix: the tangent at the last converged state (K at first),
        # factored once per state; the next state's Newton steps are near it
        self.P = self.K.duplicate(copy=True)
        self.P.setOption(PETSc.Mat.Option.SPD, False)
        self.solver = TangentSolver(T, self.P, lm.owned_coords, direct=self.direct)
        self._E_el = None
        self._f = self.vec()  # the loads of the current Newton solve
        self._f_state = self.vec()  # the loads of the last converged state
        self._E_state = None  # and its moduli per element
        self._tangent_current = False  # T is the tangent at self.state for the current E
        self.state = self.vec()  # the last converged state
        self.newton_iterations = 0
        self.newton_solves = 0
        self.snes = self._make_snes()

    # ---------------------------------------------------------------- materials
    def set_moduli(self, E, nu=None):
        if nu is not None and not np.array_equal(np.asarray(nu, dtype=np.float64), self.poisson):
            raise InputError("the neo-Hookean model keeps its Poisson ratios", collective=True)
        first = self._E_el is None
        changed = super().set_moduli(E, None)
        if first:  # no converged state yet: precondition with K(E), the tangent at rest
            self._precondition_with(self.K)
        E = np.asarray(E, dtype=np.float64)
        self._E_el = E[self._rid]
        d = self.K.getDiagonal()
        self._fixed_diag = d.sum() / d.getSize()
        d.destroy()
        if changed:
            self._tangent_current = False
        return changed

    def _lame(self, unit=False):
        if unit:
            return self._l1, self._m1
        return self._l1 * self._E_el, self._m1 * self._E_el

    # ---------------------------------------------------------------- element loops
    def _element_u(self, u):
        self._gather.scatter(u, self._local, PETSc.InsertMode.INSERT_VALUES, PETSc.ScatterMode.FORWARD)
        return self._local.getArray(readonly=True).reshape(-1, 3)[self.lm.tets]

    def internal_force(self, u, out, elements=None, unit=False):
        """out = f_int(u) (with the fixed dofs zeroed); elements: a mask of the local
        elements to sum (a region's), unit: at E = 1.  Returns min J over them (this rank)."""
        ue = self._element_u(u)
        lam, mu = self._lame(unit)
        sel = np.arange(len(ue)) if elements is None else np.flatnonzero(elements)
        out.zeroEntries()
        jmin = np.inf
        for s in range(0, len(sel), KERNEL_CHUNK):
            e = sel[s:s + KERNEL_CHUNK]
            fe, J = internal_forces(self._G[e], self._V[e], lam[e], mu[e], ue[e])
            jmin = min(jmin, float(J.min()))
            out.setValuesBlocked(self._gl[e].ravel().astype(PETSc.IntType), fe.ravel(), PETSc.InsertMode.ADD_VALUES)
        out.assemblyBegin()
        out.assemblyEnd()
        self.zero_fixed(out)
        return jmin

    def assemble_tangent(self, u):
        """T = d f_int / du at u, with the fixed dofs' rows and columns zeroed (diagonal kept
        at the scale of K's)."""
        T = self.T
        T.zeroEntries()
        ue = self._element_u(u)
        lam, mu = self._lame()
        a, b = np.repeat(np.arange(4), 4), np.tile(np.arange(4), 4)
        for s in range(0, len(ue), KERNEL_CHUNK):
            e = slice(s, s + KERNEL_CHUNK)
            blocks = tangent_blocks(self._G[e], self._V[e], lam[e], mu[e], ue[e]).reshape(-1, 16, 9)
            gl = self._gl[e]
            rows = gl[:, a].reshape(-1, 1).astype(PETSc.IntType)
            cols = gl[:, b].reshape(-1, 1).astype(PETSc.IntType)
            T.setValuesBlockedRCV(rows, cols, blocks.reshape(-1, 9), PETSc.InsertMode.ADD_VALUES)
        T.assemblyBegin()
        T.assemblyEnd()
        T.zeroRowsColumns(self._fixed_rows, diag=self._fixed_diag)
        self._tangent_current = True

    # ---------------------------------------------------------------- Newton
    def _make_snes(self):
        snes = PETSc.SNES().create(comm=PETSc.COMM_WORLD)
        snes.setOptionsPrefix("hyper_")
        snes.setType(PETSc.SNES.Type.NEWTONLS)  # its default line search is backtracking (bt)
        r = self.vec()
        snes.setFunction(self._residual, r)
        snes.setJacobian(self._jacobian, self.T, self.P)
        snes.setKSP(self.solver.ksp)
        snes.setTolerances(rtol=NEWTON_RTOL, atol=1e-12, stol=0.0, max_it=NEWTON_MAX_IT)
        snes.setMaxLinearSolveFailures(1 << 30)  # an unconverged GMRES still gives a step (NEWTON_KSP_MAX_IT)
        snes.setLineSearchPreCheck(self._keep_elements)
        snes.setFromOptions()
        snes.setConvergenceTest(self._converged)
        self.solver.krylov()  # SNES's set-up read -elast_ksp_type again
        self._r = r
        self._history = []
        return snes

    def _converged(self, snes, it, norms):
        """SNES's convergence test: |R| <= atol (set per solve, NEWTON_RTOL |f|), at most
        max_it iterations, and a stall (|R| not halved in STALL_ITS iterations) is a failure:
        continuation then takes a shorter load step, cheaper than iterating on."""
        _, _, fnorm = norms
        R = PETSc.SNES.ConvergedReason
        if it == 0:
            self._history = []
        self._history.append(fnorm)
        _, atol, _, max_it = snes.getTolerances()
        if not np.isfinite(fnorm):
            return R.DIVERGED_FNORM_NAN
        if fnorm <= atol:
            return R.CONVERGED_FNORM_ABS
        if it >= max_it:
            return R.DIVERGED_MAX_IT
        if it >= STALL_ITS and fnorm > 0.5 * self._history[it - STALL_ITS]:
            return R.DIVERGED_DTOL
        return R.ITERATING

    def _keep_elements(self, x, y):
        """The line search's pre-check: shorten the Newton step (the trial is x - y) until
        no element loses more than KEEP_J of its volume ratio J in it, so that the line
        search starts from a state that exists (a folded element has no energy) and takes
        the full step near equilibrium.  Returns whether y changed."""
        ux = self._element_u(x).copy()
        uy = self._element_u(y).copy()
        G = self._G
        J0 = det_inv(deformation_gradients(G, ux))[0]
        scale = 1.0
        for _ in range(30):
            J1 = det_inv(deformation_gradients(G, ux - scale * uy))[0]
            ok = self.comm.allreduce(bool(np.all(J1 >= KEEP_J * J0)), op=MPI.LAND)
            if ok:
                break
            scale *= 0.5
        if scale < 1.0:
            y.scale(scale)
            return True
        return False

    def _residual(self, snes, x, F):
        jmin = self.internal_force(x, F)
        if self.comm.allreduce(jmin, op=MPI.MIN) <= 0.0:
            # a folded element has no energy: say so by a residual the line search backs off from
            F.set(1e30)
            return
        F.axpy(-1.0, self._f)
        a = F.getArray().reshape(-1, 3)
        a[self.stiffness.fixed_owned] = self._fixed_diag * x.getArray(readonly=True).reshape(-1, 3)[
            self.stiffness.fixed_owned]

    def _jacobian(self, snes, x, J, P):
        self.assemble_tangent(x)
        if self.solver.ksp.getIterationNumber() > REFACTOR_ITS:
            # the last step's GMRES needed many iterations: this iterate is far from the
            # state P was factored at, and one factorization costs a few tens of them
            self._precondition_with(self.T)

    def _precondition_with(self, M):
        """The preconditioner's matrix := M (the tangent, or K); rebuilt at the next solve."""
        M.copy(self.P, structure=PETSc.Mat.Structure.SAME_NONZERO_PATTERN)

    def _newton(self, f, u):
        """Newton from u; (converged, iterations)."""
        f.copy(self._f)
        # converged at |R| <= NEWTON_RTOL |f|, also from a start close to the answer, whose
        # own residual is no scale (rtol alone would ask for round-off)
        self.snes.setTolerances(rtol=NEWTON_RTOL, atol=NEWTON_RTOL * max(f.norm(), 1e-300))
        ksp = self.solver.ksp
        max_it = ksp.getTolerances()[3]
        ksp.setTolerances(max_it=min(max_it, NEWTON_KSP_MAX_IT))  # a Newton step's; not the adjoint's
        try:
            self.snes.solve(None, u)
        finally:
            ksp.setTolerances(max_it=max_it)
        its = self.snes.getIterationNumber()
        self.newton_iterations += its
        self.newton_solves += 1
        return self.snes.getConvergedReason() > 0, its

    def _continuation(self, f0, E0, u0, f1, u, dt):
        """u := the equilibrium of the loads f1 at the moduli E1 (the current ones), reached
        along f(t) = f0 + t (f1 - f0), E(t) = E0 + t (E1 - E0) (per element) from u0, the
        equilibrium of f0 at E0 (R is linear in both, so the path is one of equilibria
        whatever the optimizer changed): steps in t of dt at first, halved when Newton fails,
        doubled after a solve of at most EASY_ITS iterations.  Whether it got there."""
        E1 = self._E_el
        u0.copy(u)
        last = u0.copy()
        g = f1.duplicate()
        t = 0.0
        try:
            while t < 1.0:
                s = min(1.0, t + dt)
                f0.copy(g)
                g.scale(1.0 - s)
                g.axpy(s, f1)
                self._E_el = (1.0 - s) * E0 + s * E1
                ok, its = self._newton(g, u)
                if ok:
                    t = s
                    u.copy(last)
                    if its <= EASY_ITS:
                        dt *= 2.0
                    dt = min(dt, 1.0 - t)  # a failure halves what is tried, not a step past the end
                else:
                    last.copy(u)
                    dt *= 0.5
                    if dt < MIN_LOAD_STEP:
                        return False
            return True
        finally:
            self._E_el = E1
            # T and P may hold a failed iterate's tangent: T is the state's again only once
            # reassembled (refresh; solve does it on success)
            self._tangent_current = False
            last.destroy()
            g.destroy()

    def solve(self, f, u, what="forward"):
        """The state u of the loads f (what="forward": Newton from the last converged state,
        by continuation from its loads and moduli when that fails);
        otherwise (adjoint, sensitivity) a linear solve with the tangent at the last state."""
        self.zero_fixed(f)
        if what != "forward":
            self.refresh()
            return self.solver.solve(f, u, what)
        its0 = self.newton_iterations
        # from the last converged state (u may hold another: the linear state of the initial guess)
        E0 = self._E_el if self._E_state is None else self._E_state
        # (not again from zero when that fails: along the optimizer's path a trial point
        # whose path from the last state fails is rejected, and its line search steps back)
        ok = self._continuation(self._f_state, E0, self.state, f, u, 1.0)
        if not ok:
            reason = reason_name(PETSc.SNES.ConvergedReason, self.snes.getConvergedReason())
            raise NoEquilibrium(f"the neo-Hookean equilibrium was not reached ({reason}, also by continuation in "
                                f"steps down to {MIN_LOAD_STEP:g} of the way from the last state); check -hyper_snes_monitor",
                                collective=True)
        f.copy(self._f_state)  # (self._f holds f already: the path's last step is t = 1)
        self._E_state = self._E_el.copy()
        # the tangent at the converged state, for the adjoint and sensitivity solves (its
        # factor makes them exact) and as the next Newton solve's preconditioner
        self.assemble_tangent(u)
        self._precondition_with(self.T)
        u.copy(self.state)
        return self.newton_iterations - its0

    def solve_linear(self, f, u, what="linear"):
        """K(E) u = f: the linear model's state (the tangent at rest)."""
        self.zero_fixed(f)
        return self.linear_solver.solve(f, u, what, coefficients=self.stiffness.coefficients)

    def refresh(self):
        """Before a batch of linear solves at the current state: the tangent is already its."""
        if not self._tangent_current:
            self.assemble_tangent(self.state)

    # ---------------------------------------------------------------- derivatives in E
    def derivative_products(self, lam, u, entries):
        """[lam^T dR/dE_r] for the entries (r, "E"): lam^T f_int,r(u) at unit E."""
        out = np.empty(len(entries))
        tmp = self.vec()
        for k, (r, kind) in enumerate(entries):
            if kind != "E":
                raise InputError("the neo-Hookean model has no Poisson-ratio derivatives", collective=True)
            self.internal_force(u, tmp, elements=self._rid == r, unit=True)
            out[k] = lam.dot(tmp)
        tmp.destroy()
        return out

    def derivative_apply(self, entry, u, out):
        """out = dR/dE_r = f_int,r(u) at unit E."""
        r, kind = entry
        if kind != "E":
            raise InputError("the neo-Hookean model has no Poisson-ratio derivatives", collective=True)
        self.internal_force(u, out, elements=self._rid == r, unit=True)

    def destroy(self):
        self.snes.destroy()
        self.T.destroy()
        self.P.destroy()
        self.linear_solver.destroy()
        self._f.destroy()
        self._f_state.destroy()
        self._gather.destroy()
        self._local.destroy()
        super().destroy()
