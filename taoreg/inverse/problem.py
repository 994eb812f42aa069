"""The inverse problem: objective and gradient of the registration as functions of x.

    Phi(x) = misfit(u(x)) + alpha/2 sum_v |F_v|^2 + beta/2 F.u + prior(c),   K(E) u = F = B c

(beta/2 F.u = beta/2 u^T K u is the elastic energy: among the deformations that explain the
shapes it prefers the one that costs least energy, and so smooth loads to point loads.  B
and the prior (a traction's smoothness, zero for the others) are the load model's,
taoreg.inverse.loads.)

Gradient by the adjoint method: one forward and one adjoint solve per evaluation,
    K lambda = dPhi/du,  dPhi/dc = B^T (lambda + beta u + alpha F) + dprior/dc,
    dPhi/dE_r = -(lambda + beta/2 u)^T K_r u,  dPhi/dnu_r = -(lambda + beta/2 u)^T (dK/dnu_r) u.
The seed's route (Eqs. 7-8), one solve per parameter, is kept for checking and benchmarks:
    K J_j = B e_j (loads),  K J_j = -K_r u (E),  dPhi/dx_j = J_j^T dPhi/du.
"""
import numpy as np

from ..errors import NoEquilibrium

# How the gradient is computed: one adjoint solve, or one solve per parameter (the seed's).
GRADIENTS = ("adjoint", "jacobian")
# Phi reported at a trial point without equilibrium, relative to the last evaluated Phi
# (objective_gradient): far above it, so that the line search's interpolation steps well back.
NO_EQUILIBRIUM_RISE = 10.0


class RegistrationProblem:
    """Phi(x) and its gradient for the optimizer: the forward model, the surface misfit and the
    parameters wired together, with the counts of the solves and the best point evaluated.

    u, f, lam, dphi are the work Vecs of the last evaluation (state, forces, adjoint, dPhi/du).
    """

    def __init__(self, forward, misfit, params, force_penalty=0.0, gradient=GRADIENTS[0], energy_penalty=0.0):
        """force_penalty alpha and energy_penalty beta of Phi (0: none); gradient: one of GRADIENTS."""
        self.forward = forward
        self.misfit = misfit
        self.params = params
        self.alpha = float(force_penalty)
        self.beta = float(energy_penalty)
        self.gradient_method = gradient
        self.u, self.f = forward.vec(), forward.vec()
        self.lam, self.dphi = forward.vec(), forward.vec()
        self.forward_solves = 0
        self.adjoint_solves = 0
        self.sensitivity_solves = 0
        self.last = None  # (x copy, Phi, misfit sums, E) of the last evaluation
        self.best = None  # (Phi, x copy) of the lowest objective evaluated so far
        self._last_gradient = None  # [Phi, dPhi/dx] of the last evaluation that had an equilibrium

    # ---------------------------------------------------------------- evaluation
    def _count(self, name, n=1):
        """Count n solves of the kind `name` after they were made: solves of K only (the
        forward model's Galerkin solves, `reduced_last`, are counted by its basis)."""
        if not getattr(self.forward, "reduced_last", False):
            setattr(self, name, getattr(self, name) + n)

    def _solve_state(self, x):
        E = self.params.E(x)
        self.forward.set_moduli(E, self.params.nu(x))
        self.params.force_vector(x, self.f)
        self.forward.solve(self.f, self.u, "forward")
        self._count("forward_solves")
        return E

    def linear_state(self, x):
        """self.u := the state of the linear model at x, K(E) u = F (for the linear material
        the state itself; one solve)."""
        self.forward.set_moduli(self.params.E(x), self.params.nu(x))
        self.params.force_vector(x, self.f)
        self.forward.solve_linear(self.f, self.u)
        self._count("forward_solves")

    def _penalty(self, x):
        """The force and energy penalties at x (after the forward solve)."""
        out = self.params.loads.prior(self.params.load_values(x))
        if self.alpha:
            out += 0.5 * self.alpha * self.params.loads.squared_norm(self.params.load_values(x), self.f)
        if self.beta:
            out += 0.5 * self.beta * self.f.dot(self.u)
        return out

    def objective(self, x):
        """Phi(x): one forward solve (+inf where the loads have no equilibrium: NoEquilibrium)."""
        try:
            E = self._solve_state(x)
        except NoEquilibrium:
            return self._no_equilibrium(x)
        phi = self.misfit(self.u) + self._penalty(x)
        self._remember(x, phi, E)
        return phi

    def objective_gradient(self, x, g):
        """Phi(x), and dPhi/dx written into g: one forward and one adjoint solve (adjoint route),
        or one solve per parameter (jacobian route, gradient="jacobian").

        Where the equilibrium was not reached (NoEquilibrium, a finite-strain model), the
        value is NO_EQUILIBRIUM_RISE times the Phi of the last objective_gradient evaluation
        that had one (+ 1 mm^2), with its gradient: a trial point worse than where the line
        search came from, along a direction it knows to descend, so that it backtracks.  Not
        +inf: TAO's More-Thuente line search cannot interpolate from it (BLMVM stops with
        DIVERGED_LS_FAILURE).  Only before any such evaluation is it +inf (with g = 0)."""
        try:
            E = self._solve_state(x)
        except NoEquilibrium:
            phi = self._no_equilibrium(x)
            if self._last_gradient is not None:
                self._last_gradient[1].copy(g)
                return NO_EQUILIBRIUM_RISE * self._last_gradient[0] + 1.0
            g.set(0.0)
            return phi
        phi = self.misfit(self.u, grad=self.dphi) + self._penalty(x)
        if self.gradient_method == "jacobian":
            self._gradient_jacobian(x, g)
        else:
            self._gradient_adjoint(x, g)
        self._remember(x, phi, E)
        if self.forward.nonlinear:  # only a nonlinear model has points without equilibrium
            if self._last_gradient is None:
                self._last_gradient = [phi, g.copy()]
            else:
                self._last_gradient[0] = phi
                g.copy(self._last_gradient[1])
        return phi

    def _gradient_adjoint(self, x, g):
        p = self.params
        self.forward.solve(self.dphi, self.lam, "adjoint")  # K symmetric: K^T lambda = dPhi/du
        self._count("adjoint_solves")
        if self.beta:
            # d(F.u/2)/dF = u and d/dE_r = -u^T K_r u / 2: add beta/2 u to the adjoint
            self.lam.axpy(0.5 * self.beta, self.u)
        dE = -self.forward.derivative_products(self.lam, self.u, p.materials)
        dc = p.loads.gradient(self.lam, self.u, 0.5 * self.beta, self.alpha, p.load_values(x))
        p.gradient(g, dE, dc + p.loads.prior_gradient(p.load_values(x)))

    def _gradient_jacobian(self, x, g):
        """The seed's sensitivity route: one solve per parameter (collective, slow)."""
        p, fw = self.params, self.forward
        rhs, J = fw.vec(), fw.vec()
        dE = np.zeros(p.n_E)
        for k, entry in enumerate(p.materials):
            self._sensitivity(entry, 1.0, rhs, J)
            dE[k] = J.dot(self.dphi)
        self._count("adjoint_solves", p.n_E)  # counted as sensitivity solves
        # load parameters: J_j = K^-1 B e_j, in the global order of x's load entries
        dc_all = []
        for _ in p.loads.columns(rhs):
            J.set(0.0)
            fw.solve(rhs, J, "sensitivity")
            dc_all.append(J.dot(self.dphi))
        self._count("adjoint_solves", len(dc_all))
        counts = fw.comm.allgather(p.loads.n_local)
        start = sum(counts[:fw.comm.rank])
        dc = np.array(dc_all[start:start + counts[fw.comm.rank]])
        if self.beta:
            dE = dE - 0.5 * self.beta * fw.derivative_products(self.u, self.u, p.materials)
        rhs.set(0.0)  # the penalties' part: B^T (beta u + alpha F), as in the adjoint route with lambda = 0
        dc = dc + p.loads.gradient(rhs, self.u, self.beta, self.alpha, p.load_values(x))
        dc = dc + p.loads.prior_gradient(p.load_values(x))
        p.gradient(g, dE, dc)
        rhs.destroy()
        J.destroy()

    def _sensitivity(self, entry, scale, rhs, out):
        """out = du/dtheta * scale = -scale K^-1 (dK/dtheta) u at the current state for the
        material entry (r, "E") or (r, "nu") (one solve; rhs: work Vec)."""
        self.forward.derivative_apply(entry, self.u, rhs)
        rhs.scale(-scale)
        out.set(0.0)  # another column's solution is no useful initial guess
        self.forward.solve(rhs, out, "sensitivity")

    def gauss_newton_E(self, x):
        """The Gauss-Newton approximation of d2Phi/dx_E2 at x ((n_E, n_E), on every rank)."""
        return self.gauss_newton(x, "E")

    def gauss_newton(self, x, block="E", patch_mm=None):
        """The Gauss-Newton approximation of Phi's Hessian in the material entries of x (block "E"),
        its load entries ("loads", for a load model of few parameters) or both ("all", E
        first), at x, on every rank; with patch_mm, also the residuals' scores per surface
        patch in the same entries (SurfaceMisfit.patch_scores), returned as (H, S), and H
        then of the surface term alone (both are the uncertainty's: the contours' errors).

        J^T G J, with the misfit's Gauss-Newton matrix G and the sensitivities
        J_r = du/dx_r = -E0_r K^-1 K_r u of the moduli (-nu0_r K^-1 dK/dnu_r u of the ratios) and J_j = load_scale K^-1 B e_j of the
        loads (a solve each, which reuse the factor of the current K), plus the penalties'
        exact parts beta J^T K J and alpha load_scale^2 B^T B.  It leaves out the terms of phi's
        curvature and of u's second derivative in E, which vanish as the surfaces meet."""
        p, fw = self.params, self.forward
        self.state_at(x)  # self.u is the state of the last evaluation
        n_E = p.n_E if block in ("E", "all") else 0
        n_c = p.loads.n_params if block in ("loads", "all") else 0
        J = [fw.vec() for _ in range(n_E + n_c)]
        rhs = fw.vec()
        # one factor of this K for all the columns: with the lagged factor of an earlier E
        # each column took 5-15 CG iterations, together more than a factorization
        fw.refresh()
        try:
            for k, entry in enumerate(p.materials[:n_E]):
                self._sensitivity(entry, p.material_scale[k], rhs, J[k])
                self._count("sensitivity_solves")
            if n_c:
                for k, _ in enumerate(p.loads.columns(rhs), start=n_E):
                    rhs.scale(p.load_scale)
                    J[k].set(0.0)
                    fw.solve(rhs, J[k], "sensitivity")
                    self._count("sensitivity_solves")
            H = (self.misfit.surface if patch_mm is not None else self.misfit).gauss_newton(self.u, J)
            S = None if patch_mm is None else self.misfit.patch_scores(self.u, J, patch_mm)
            if n_c and self.alpha:
                H[n_E:, n_E:] += self.alpha * p.load_scale ** 2 * p.loads.gram()
            if self.beta:
                for a in range(len(J)):
                    fw.K.mult(J[a], rhs)
                    for b in range(len(J)):
                        H[a, b] += self.beta * J[b].dot(rhs)
        finally:
            for v in J + [rhs]:
                v.destroy()
        return H if patch_mm is None else (H, S)

    def _no_equilibrium(self, x):
        """The state is left at the last equilibrium (the model's); this point is not remembered."""
        self.forward.state.copy(self.u)
        self.last = None
        return float("inf")

    def _remember(self, x, phi, E):
        self.last = (x.copy(), phi, self.misfit.last.copy(), E.copy())
        if self.best is None or phi < self.best[0]:
            self.best = (phi, self.last[0])  # last's copy of x: nothing writes into it

    def state_at(self, x):
        """(Phi, misfit sums, E) at x, from the last evaluation if it was there."""
        if self.last is not None:
            xl, phi, sums, E = self.last
            diff = xl.copy()
            diff.axpy(-1.0, x)
            same = diff.norm() == 0.0
            diff.destroy()
            if same:
                return phi, sums, E
        phi = self.objective(x)
        if self.last is None:  # no equilibrium there (a finite-strain model): the run stops early
            raise NoEquilibrium("the model reached no equilibrium under these loads and moduli (the optimizer's "
                                "point): more load than the material carries", collective=True)
        return phi, self.misfit.last.copy(), self.last[3]

    def forget(self):
        """Forget the points evaluated so far (the best, the last, its gradient): after the
        parameters' bounds changed (a refit's hold), none of them may be gone back to."""
        self.best = self.last = None
        if self._last_gradient is not None:
            self._last_gradient[1].destroy()
            self._last_gradient = None

    def destroy(self):
        for v in (self.u, self.f, self.lam, self.dphi):
            v.destroy()
        if self._last_gradient is not None:
            self._last_gradient[1].destroy()
