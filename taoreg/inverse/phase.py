"""One phase of the optimizer (taoreg.inverse.optimizer): a TAO BLMVM solve over one index
set of x (the load entries, the material entries, or all of x in joint mode).

An E phase starts BLMVM from the Gauss-Newton Hessian of Phi in E (its initial Hessian H0,
recomputed at every E phase; E_gauss_newton); so does a load phase of a load model with few
parameters (pressure), and a joint optimization of those.  Without it, the first step of an E phase
comes from the quasi-Newton memory of the previous E phase, learnt under other forces, or
from a scaled gradient, and such steps can send E to its bounds, each costing a
refactorization before the line search comes back (README, How it works).  With a step
bound, H0 is damped (Levenberg-Marquardt) until its step changes no free entry of x by more
than the bound; a joint phase whose Gauss-Newton model predicts less than `alternate_rtol`
is not run.  A material entry held at its initial value (ParameterSpace.hold) is cut from
H0.  Collective: x and its part are distributed PETSc Vecs, H0 is whole on every rank.
"""
import numpy as np
from petsc4py import PETSc

from .parameters import cut_entries

# An alternating phase ends when its projected gradient has dropped by this factor (TAO's
# gttol): the E phases (a few moduli) get there in a few iterations, after which further
# iterations no longer move Phi while each still costs two solves.
PHASE_GTTOL = 1e-3
MAX_DAMPING = 1e6  # the largest lam of the step bound's damping (Phase._bounded)
# The reason of a joint phase skipped because its Gauss-Newton model has nothing to gain.
GN_CONVERGED = "CONVERGED_GAUSS_NEWTON_MODEL"


class Phase:
    """A TAO BLMVM solver over one index set of x, with the scatters between x and its part."""

    def __init__(self, opt, x, iset, name, max_it, joint):
        self.opt, self.name, self.cycle = opt, name, 0
        self.x = x
        self._part(x, iset)
        self.tao = self._tao(max_it, joint)

    def _part(self, x, iset):
        """The phase's part of x (xp), its bounds, and the scatter between x and it (None:
        the phase optimizes all of x)."""
        self.G = x.duplicate()
        lb, ub = self.opt.params.bounds()
        if iset is None:
            self.xp, self.scatter = x.duplicate(), None
            self.lb, self.ub = lb, ub
        else:
            self.xp = PETSc.Vec().createMPI((iset.getLocalSize(), PETSc.DECIDE), comm=PETSc.COMM_WORLD)
            self.scatter = PETSc.Scatter().create(x, iset, self.xp, None)
            self.lb, self.ub = self.xp.duplicate(), self.xp.duplicate()
            self._forward(lb, self.lb)
            self._forward(ub, self.ub)
            lb.destroy()
            ub.destroy()
        self.la, self.ua = self._whole(self.lb), self._whole(self.ub)  # fixed for the phase's life

    def _tao(self, max_it, joint):
        """TAO BLMVM over the part: its objective and gradient, monitor, bounds, the
        Gauss-Newton H0 of an E phase, and the phase's tolerances before -tao_* options."""
        opt, problem = self.opt, self.opt.problem

        def objgrad(tao, xs, g):
            if self.scatter is None:
                return problem.objective_gradient(xs, g)
            self._reverse(xs, self.x)
            phi = problem.objective_gradient(self.x, self.G)
            self._forward(self.G, g)
            return phi

        def monitor(tao):
            # iteration 0 of a phase is its start (the previous phase's end): recorded too, so
            # that the history shows every phase, also one that ends without a step
            its, f, gnorm, _, _, _ = tao.getSolutionStatus()
            self._to_x(tao.getSolution())
            opt._record(self.x, self.name, self.cycle, its, gnorm)

        tao = PETSc.TAO().create(comm=PETSc.COMM_WORLD)
        tao.setType(PETSc.TAO.Type.BLMVM)
        self.H0 = None
        self.block = self._gauss_newton_block()
        if self.block is not None:  # set before the first solve: TAO's set-up reads it
            self.H0 = _SmallMatrix(self.xp)
            tao.setLMVMH0(self.H0.mat)
        tao.setObjectiveGradient(objgrad, self.xp.duplicate())
        tao.setVariableBounds((self.lb, self.ub))
        tao.setMonitor(monitor)
        tao.setMaximumIterations(max_it)
        if not joint:
            tao.setTolerances(gttol=PHASE_GTTOL)  # before setFromOptions: -tao_gttol overrides it
        db = PETSc.Options()
        if not db.hasName("tao_blmvm_recycle"):
            db.setValue("tao_blmvm_recycle", "1")
            tao.setFromOptions()
            db.delValue("tao_blmvm_recycle")
        else:
            tao.setFromOptions()
        if not joint:
            tao.setMaximumIterations(max_it)
        return tao

    def _gauss_newton_block(self):
        """Which Gauss-Newton matrix starts this phase's BLMVM ("E", "loads", "all"), if any:
        the E phases' (E_gauss_newton), and with a load model of few parameters the load
        phases' and a joint optimization's."""
        small = self.opt.params.loads.small
        if self.name == "E":
            return "E" if self.opt.settings.E_gauss_newton else None
        if self.name == "F":
            return "loads" if small else None
        if self.name == "joint":
            return "all" if small else None
        return None

    def _forward(self, full, part):
        self.scatter.scatter(full, part, PETSc.InsertMode.INSERT_VALUES, PETSc.ScatterMode.FORWARD)

    def _reverse(self, part, full):
        self.scatter.scatter(part, full, PETSc.InsertMode.INSERT_VALUES, PETSc.ScatterMode.REVERSE)

    def _to_x(self, xs):
        if self.scatter is None:
            xs.copy(self.x)
        else:
            self._reverse(xs, self.x)

    def solve(self, x):
        """One TAO solve from x, x updated; None, or the reason it was not run (a joint
        phase whose Gauss-Newton model predicts less than `alternate_rtol`)."""
        self.x = x
        if self.H0 is not None:
            H = self.opt.problem.gauss_newton(x, self.block)
            test = self.name == "joint" and self.opt.settings.alternate_rtol > 0
            bound = self.opt.step_bound
            # one gradient at x, for the test, the bound and the active set
            at = self._gradient_at(x) if test or bound else None
            active = ~at["free"] if at is not None else self._at_bound(x)
            if self.block != "loads":  # the material entries first: a held one cut from the rest
                active[sorted(self.opt.params.held)] = True
            H = _cut(H, active)
            if test and self._nothing_to_gain(at, H):
                self.H0.set(H)
                self.opt._record(x, self.name, self.cycle, 0, at["gnorm"])  # its iteration 0
                return GN_CONVERGED
            self.H0.set(self._bounded(at, H, bound) if bound else H)
        if self.scatter is None:
            x.copy(self.xp)
        else:
            self._forward(x, self.xp)
        self.tao.solve(self.xp)
        self._to_x(self.xp)
        return None

    def _gradient_at(self, x):
        """Phi at x and this phase's part of x and of the gradient, whole on every rank, with
        its bounds, and which entries are free: not at a bound with the gradient pushing
        outward (BLMVM projects those back, so no model step moves them).  One evaluation."""
        g = x.duplicate()
        phi = self.opt.problem.objective_gradient(x, g)
        if self.scatter is None:
            gp, xp = g, x
        else:
            gp, xp = self.xp.duplicate(), self.xp.duplicate()
            self._forward(g, gp)
            self._forward(x, xp)
        ga, xa, la, ua = self._whole(gp), self._whole(xp), self.la, self.ua
        gnorm = gp.norm()
        g.destroy()
        if gp is not g:
            gp.destroy()
            xp.destroy()
        free = ~(((xa <= la) & (ga > 0)) | ((xa >= ua) & (ga < 0)))
        return dict(phi=phi, g=ga, gnorm=gnorm, free=free)

    def _at_bound(self, x):
        """Which entries of this phase's part of x sit at a bound (whole on every rank)."""
        xp = x if self.scatter is None else self.xp.duplicate()
        if xp is not x:
            self._forward(x, xp)
        xa = self._whole(xp)
        if xp is not x:
            xp.destroy()
        return (xa <= self.la) | (xa >= self.ua)

    @staticmethod
    def _whole(v):
        """The entries of a distributed Vec, whole on every rank (collective)."""
        return np.concatenate(v.getComm().tompi4py().allgather(v.getArray(readonly=True).copy()))

    def _bounded(self, at, H, bound):
        """H + lam diag(H), lam the smallest (in factors of 4 from 1e-3, at most MAX_DAMPING)
        for which the step -H^-1 g (at: _gradient_at) changes no free entry by more than
        `bound` (H itself when its step already does)."""
        ga, free = at["g"], at["free"]
        Hs = 0.5 * (H + H.T)
        D = np.diag(np.maximum(np.diag(Hs), 1e-12 * max(np.trace(Hs), 1e-300)))
        lam = 0.0
        while True:
            try:
                step = np.linalg.solve(Hs + lam * D, ga)
            except np.linalg.LinAlgError:
                step = np.full_like(ga, np.inf)
            if np.all(np.isfinite(step)) and np.abs(step[free]).max(initial=0.0) <= bound:
                break
            if lam >= MAX_DAMPING:
                break  # H + lam D is then about lam D: a scaled gradient step
            lam = 1e-3 if lam == 0.0 else 4.0 * lam
        return Hs + lam * D

    def _nothing_to_gain(self, at, H):
        """Whether the Gauss-Newton model at x, Phi(x + d) ~ Phi + g.d + d.H d / 2, predicts
        at best a decrease g.H^-1 g / 2 below alternate_rtol Phi over the free variables
        (at: _gradient_at(x)): then the cycle could not pass the alternating scheme's own
        test, and its solves (about a quarter of a registration at convergence, spent by
        line searches on rounding) are saved."""
        ga, free = at["g"], at["free"]
        Hf = 0.5 * (H + H.T)[np.ix_(free, free)]
        Hf = Hf + 1e-10 * max(np.trace(Hf), 1e-300) * np.eye(len(Hf))
        try:
            gain = 0.5 * float(ga[free] @ np.linalg.solve(Hf, ga[free])) if free.any() else 0.0
        except np.linalg.LinAlgError:
            return False
        return bool(np.isfinite(gain) and gain <= self.opt.settings.alternate_rtol * at["phi"])

    def destroy(self):
        self.tao.destroy()
        if self.H0 is not None:
            self.H0.mat.destroy()
        for v in (self.G, self.xp, self.lb, self.ub):
            v.destroy()
        if self.scatter is not None:
            self.scatter.destroy()


def _cut(H, active):
    """H with the rows and columns of the `active` entries (at a bound, held there by the
    gradient) cut from the others, their diagonal kept.

    BLMVM steps along d = -H0^-1 P(g), P(g) the gradient with the active entries zeroed, and
    projects the trial points onto the bounds.  With the active entries coupled to the others
    in H0, d moves them off their bound, against their own gradient, by as much as the
    coupling says, and g.d can be positive: the line search then fails at the phase's first
    step (seen with an organ's E at its lower bound, boundary 1 and lunglike 1 of the
    comparison).  Cut, d is zero on them and -H_ff^-1 g_f on the free entries: the Newton
    step of the free entries alone, a descent direction."""
    return cut_entries(H, np.flatnonzero(active))


class _SmallMatrix:
    """A small dense SPD matrix (the E block) as a PETSc Mat with a solve, held whole on every
    rank and applied to the entries of a Vec that rank owns (all on rank 0 for the E entries).
    BLMVM uses it as its initial Hessian H0: MatSolve applies H0^-1 to the gradient."""

    def __init__(self, like):
        n, N = like.getLocalSize(), like.getSize()
        self.H = np.eye(N)
        self.mat = PETSc.Mat().createPython([(n, N), (n, N)], self, comm=like.getComm())
        self.mat.setUp()

    def set(self, H):
        """H: (N, N), the same on every rank.  Regularized by 1e-10 of its trace, so that a
        modulus that does not change Phi (an organ without surface) leaves it invertible."""
        H = 0.5 * (H + H.T)
        tr = np.trace(H)
        if not np.isfinite(tr) or tr <= 0.0:
            H = np.eye(len(H))
        else:
            H = H + 1e-10 * tr * np.eye(len(H))
        self.H = H
        self.mat.assemble()  # a new state: PETSc must not keep anything computed from the old H

    def _apply(self, x, y, f):
        a = x.getArray(readonly=True)
        if len(a):
            y.getArray()[:] = f(a)

    def mult(self, mat, x, y):
        self._apply(x, y, lambda a: self.H @ a)

    def solve(self, mat, b, x):
        self._apply(b, x, lambda a: np.linalg.solve(self.H, a))
