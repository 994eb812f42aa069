"""TAO BLMVM on the registration, jointly or alternating between forces and elasticities.

The seed's alternating scheme (section 2.2): n iterations on the forces with E fixed, then
n on E with the forces fixed, repeated until a cycle improves Phi by less than a relative
tolerance.  Each phase is a TAO solve restricted to an index set of x (the load entries or
the E entries).  In joint mode each cycle is one TAO solve over all of x: a restart, from a
fresh Gauss-Newton H0 with a few load parameters.  Any PETSc -tao_* option applies to every
phase; the length of a phase is alternate_its (in joint mode -tao_max_it overrides it).  A phase also ends when its projected gradient has fallen
below PHASE_GTTOL times its value at the phase's start (TAO's gttol; -tao_gttol overrides).

An E phase starts BLMVM from the Gauss-Newton Hessian of Phi in E (its initial Hessian H0,
recomputed at every E phase; E_gauss_newton); so does a load phase of a load model with few
parameters (pressure), and a joint optimization of those.  Without it, the first step of an E phase
comes from the quasi-Newton memory of the previous E phase, learnt under other forces, or
from a scaled gradient, and such steps can send E to its bounds, each costing a
refactorization before the line search comes back (README, How it works).
"""
import time
from dataclasses import dataclass

import numpy as np
from petsc4py import PETSc

from ..errors import Alert, SolverError
from ..fem.solver import LAG_MAX_ITS, reason_name
from ..labels import check_flag, check_number, label_name

# An alternating phase ends when its projected gradient has dropped by this factor (TAO's
# gttol): the E phases (a few moduli) get there in a few iterations, after which further
# iterations no longer move Phi while each still costs two solves.
PHASE_GTTOL = 1e-3


@dataclass(frozen=True)
class OptimizerSettings:
    """How the parameters are optimized.

    alternate: the seed's alternating force and elasticity phases (False: all parameters
    jointly; None: alternate with many load parameters (nodal loads), jointly with a few
    (pressures), where E and the loads trade off against each other and phases that hold
    one of them still converge slowly); alternate_its: TAO iterations per phase; alternate_cycles: at most this many
    force+elasticity cycles; alternate_rtol: stop when a cycle improves Phi by less than this
    (relative); rms_tol: stop when the RMS surface distance is below it (mm); lag_pc: through
    an E phase, precondition CG with the factor of an earlier E, refactored when more than
    lag_max_its CG iterations would be needed; E_gauss_newton: start each E phase from the
    Gauss-Newton Hessian of Phi in E; step_bound: a Gauss-Newton start's step changes no
    entry of x by more than this (Levenberg-Marquardt damping of H0; x is scaled so that a
    unit step changes the displacement by about its own size), None: NONLINEAR_STEP_BOUND
    with a nonlinear forward model (finite strain, whose equilibrium must be found by
    Newton from the last state), no bound with the linear one; 0: no bound.
    """

    alternate: bool = None
    alternate_its: int = 5
    alternate_cycles: int = 20
    alternate_rtol: float = 1e-3
    rms_tol: float = 1e-3
    lag_pc: bool = True
    lag_max_its: int = LAG_MAX_ITS
    E_gauss_newton: bool = True
    step_bound: float = None

    def __post_init__(self):
        set_ = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731 (frozen)
        set_("alternate", check_flag(self.alternate, "alternate", none=True))
        for name in ("alternate_its", "alternate_cycles", "lag_max_its"):
            set_(name, check_number(getattr(self, name), name, low=1, integer=True))
        for name in ("alternate_rtol", "rms_tol"):
            set_(name, check_number(getattr(self, name), name, low=0.0))
        set_("step_bound", check_number(self.step_bound, "step_bound", low=0.0, none=True))
        for name in ("lag_pc", "E_gauss_newton"):
            set_(name, check_flag(getattr(self, name), name))


# The step bound with a nonlinear forward model (OptimizerSettings.step_bound): the
# Gauss-Newton step of the linearization, taken whole, asked the neo-Hookean model for loads
# and moduli (E halved, loads doubled) whose equilibrium Newton could not reach from the last
# state, and every such trial point cost tens of Newton iterations before being rejected.
NONLINEAR_STEP_BOUND = 0.25
MAX_DAMPING = 1e6  # the largest lam of that damping (_Phase._bounded)
# A cycle made Phi worse when it rose by more than this (relative): below it, the rise is the
# rounding of solves to their tolerance (1e-12 was seen at convergence).
WORSE_RTOL = 1e-8
# The reason of a joint phase skipped because its Gauss-Newton model has nothing to gain.
GN_CONVERGED = "CONVERGED_GAUSS_NEWTON_MODEL"


class Optimizer:
    """TAO BLMVM over the parameters of a RegistrationProblem, in alternating phases or jointly,
    keeping the history of every iteration and the reason each phase and the whole run stopped."""

    def __init__(self, problem, settings=None, log=print, names=None, on_phase_end=None, resume=None,
                 contour_uncertainty=0.0):
        """settings: OptimizerSettings; log(text): progress lines (parameter names marked, see
        taoreg.errors), and as a taoreg.errors.Alert why the run stopped early or got worse;
        names: {label: name} for them; on_phase_end(x, cycle, phase, cycle_start_objective):
        called after every phase (the checkpoint); resume: (cycle, phase,
        cycle_start_objective) of a checkpoint to go on from; contour_uncertainty (mm): with
        many load parameters, the optimization also stops once the RMS surface distance is
        below it (the discrepancy principle: a closer fit would fit the contours' errors)."""
        self.problem = problem
        self.params = problem.params
        self.settings = s = settings or OptimizerSettings()
        self.log = log
        alternate = not self.params.loads.small if s.alternate is None else s.alternate
        self.alternate = alternate and self.params.n_E > 0
        self.names = names or {}
        self.on_phase_end = on_phase_end or (lambda *args: None)
        self.resume = resume
        # the discrepancy stop regularizes many load parameters (nodal loads) by stopping
        # before they fit the contours' errors; a few (pressures) cannot fit those, and their
        # least-squares optimum, not an earlier point, is the estimate of E
        self.contour_uncertainty = 0.0 if problem.params.loads.small else float(contour_uncertainty or 0.0)
        self.history = []
        self.reasons = []
        self.t0 = time.perf_counter()
        self.stop_reason = None
        self.converged = False
        self.solver_failure = False
        self._phases = {}
        bound = s.step_bound
        self.step_bound = (NONLINEAR_STEP_BOUND if problem.forward.nonlinear else 0.0) if bound is None \
            else float(bound)

    # ---------------------------------------------------------------- driving
    def run(self, x):
        """Optimize x in place; returns the reason the optimization stopped.

        A failed elasticity solve ends the optimization with the best parameters evaluated
        so far in x, the reason in stop_reason and converged False, instead of losing the run.
        """
        try:
            return self._run(x)
        except SolverError as exc:
            best = self.problem.best
            if best is None:
                raise
            best[1].copy(x)
            self.converged = False
            self.solver_failure = True
            self.stop_reason = (f"stopped early, keeping the best parameters so far (objective {best[0]:.6g}): "
                                f"{exc}")
            self.log(Alert(f"taoreg: {self.stop_reason}"))
            return self.stop_reason

    def _run(self, x):
        p = self.params
        s = self.settings
        if self.alternate:
            phases = (("F", p.is_F), ("E", p.is_E))
        else:
            phases = (("joint" if p.n_E else "F", None),)
        names = [name for name, _ in phases]
        first, done, resumed_start = (1, None, None) if self.resume is None else self.resume
        reason = "none"
        for cycle in range(first, s.alternate_cycles + 1):
            start = resumed_start if cycle == first and resumed_start is not None else self.problem.state_at(x)[0]
            for name, iset in phases:
                if cycle == first and done in names and names.index(name) <= names.index(done):
                    continue  # done before the checkpoint
                reason = self._phase(x, iset, name, cycle, s.alternate_its, joint=not self.alternate)
                self.on_phase_end(x, cycle, name, start)
                if self._converged_rms():
                    self.converged = True
                    self.stop_reason = (f"RMS distance below `rms_tol` ({s.rms_tol} mm)"
                                        if s.rms_tol >= self.contour_uncertainty else
                                        f"RMS distance below the contour uncertainty `contour_uncertainty` "
                                        f"({self.contour_uncertainty:.3g} mm)")
                    return self.stop_reason
            end = self.problem.state_at(x)[0]
            if reason == GN_CONVERGED:
                self.converged = True
                self.stop_reason = (f"cycle {cycle}: the Gauss-Newton model predicts a decrease of at most "
                                    f"`alternate_rtol` {s.alternate_rtol:g} (relative): converged")
                return self.stop_reason
            if not self.alternate and reason.startswith("CONVERGED"):
                # a joint phase that met TAO's own tolerances before its iteration limit has
                # nothing left for a restart to do
                self.converged = True
                self.stop_reason = f"TAO: {reason} (cycle {cycle})"
                return self.stop_reason
            if end > start * (1.0 + WORSE_RTOL):
                # a phase may end above where its cycle began (a restart from a damaged state
                # once did, by a factor 10^5): that is no convergence, and the best point is kept
                return self._worse(x, cycle, start, end, reason)
            if start - end <= s.alternate_rtol * start:
                self.converged = not reason.startswith("DIVERGED_LS")
                self.stop_reason = (f"cycle {cycle} improved the objective by {(start - end) / max(start, 1e-300):.2e}"
                                    f" (relative), below `alternate_rtol` {s.alternate_rtol:g}; "
                                    f"last TAO phase: {reason}")
                return self.stop_reason
        self.converged = False
        self.stop_reason = f"reached `alternate_cycles` {s.alternate_cycles}; last TAO phase: {reason}"
        return self.stop_reason

    def _worse(self, x, cycle, start, end, reason):
        """Stop after a cycle that made Phi worse, with the best parameters evaluated so far."""
        best = self.problem.best
        if best is not None and best[0] < end:
            best[1].copy(x)
        self.converged = False
        self.stop_reason = (f"cycle {cycle} made the objective worse ({start:.6g} -> {end:.6g}); keeping the best "
                            f"parameters so far (objective {min(end, best[0] if best else end):.6g}); last TAO "
                            f"phase: {reason}")
        self.log(Alert(f"taoreg: {self.stop_reason}"))
        return self.stop_reason

    def _converged_rms(self):
        tol = max(self.settings.rms_tol, self.contour_uncertainty)
        return tol > 0 and self.history and self.history[-1]["rms_mm"] <= tol

    def _phase(self, x, iset, name, cycle, max_it, joint=False):
        """One TAO solve over the entries `iset` of x (all of x when iset is None).

        Each phase is a new TaoSolve from the current x.  The TAO object of a phase kind is
        kept, and BLMVM recycles its quasi-Newton matrix by default (-tao_blmvm_recycle), so
        that the curvature learnt in one force phase is not thrown away at the next.
        """
        if name not in self._phases:
            self._phases[name] = _Phase(self, x, iset, name, max_it, joint)
        ph = self._phases[name]
        ph.cycle = cycle
        solver = self.problem.forward.solver
        # E changes at every evaluation of an E phase or a joint one: keep the factor or
        # preconditioner of an earlier E instead of rebuilding it each time (lag_pc, lag_max_its)
        solver.lag(self.settings.lag_pc and name in ("E", "joint"), self.settings.lag_max_its)
        try:
            predicted = ph.solve(x)
        except SolverError as exc:
            raise SolverError(f"{exc.marked} (during the {name} phase, cycle {cycle})",
                              collective=exc.collective) from None
        finally:
            solver.lag(False)
        reason = reason_name(PETSc.TAO.Reason, ph.tao.getConvergedReason()) if predicted is None else predicted
        self.reasons.append((name, cycle, reason))
        if reason.startswith("DIVERGED_LS"):
            # TAO keeps the last accepted point: the phase ends there, the next one goes on
            self.log(f"taoreg: the line search failed in the {name} phase (cycle {cycle}): the objective "
                     f"could not be decreased along the quasi-Newton direction; the phase ends at the last "
                     f"accepted point (try -tao_ls_type armijo, -tao_blmvm_recycle 0 or a larger "
                     f"`distance_spacing`)")
        return reason

    def destroy(self):
        for ph in self._phases.values():
            ph.destroy()
        self._phases = {}

    # ---------------------------------------------------------------- progress and history
    def _record(self, x, phase, cycle, its, gnorm):
        problem = self.problem
        phi, sums, E = problem.state_at(x)
        misfit = problem.misfit
        rms = misfit.rms(sums)
        total = misfit.total_rms(sums)
        labels = problem.params.labels
        est = problem.params.est
        entry = dict(phase=phase, cycle=cycle, iteration=its, objective=phi, rms_mm=total,
                     rms_by_organ={int(k): v for k, v in rms.items()},
                     E={int(labels[r]): float(E[r]) for r in range(len(labels))},
                     gradient_norm=float(gnorm), forward_solves=problem.forward_solves,
                     adjoint_solves=problem.adjoint_solves, time_s=time.perf_counter() - self.t0)
        self.history.append(entry)
        Etxt = " ".join(f"{self._name(labels[r])}={E[r]:.4g}" for r in est)
        if len(problem.params.est_nu):
            nu = problem.forward.nu  # of the state just evaluated
            Etxt += "  nu " + " ".join(f"{self._name(labels[r])}={nu[r]:.3f}" for r in problem.params.est_nu)
        organs = " ".join(f"{self._name(k)}={v:.3f}" for k, v in rms.items())
        self.log(f"taoreg: {phase:5s} cycle {cycle:2d} it {its:3d}  Phi {phi:.4e} mm^2  "
                 f"RMS {total:.4f} mm ({organs})  E[kPa] {Etxt or '-'}  |g| {gnorm:.3e}  "
                 f"solves {problem.forward_solves}+{problem.adjoint_solves}")

    def _name(self, label):
        return label_name(label, self.names)


class _Phase:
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
            # one gradient at x, for both the test and the bound
            at = self._gradient_at(x) if test or bound else None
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
        comm = x.getComm().tompi4py()
        whole = lambda v: np.concatenate(comm.allgather(v.getArray(readonly=True).copy()))  # noqa: E731
        ga, xa, la, ua = whole(gp), whole(xp), whole(self.lb), whole(self.ub)
        gnorm = gp.norm()
        g.destroy()
        if gp is not g:
            gp.destroy()
            xp.destroy()
        free = ~(((xa <= la) & (ga > 0)) | ((xa >= ua) & (ga < 0)))
        return dict(phi=phi, g=ga, gnorm=gnorm, free=free)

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
