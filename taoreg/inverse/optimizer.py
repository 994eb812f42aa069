"""TAO BLMVM on the registration, jointly or alternating between forces and elasticities.

The seed's alternating scheme (section 2.2): n iterations on the forces with E fixed, then
n on E with the forces fixed, repeated until a cycle improves Phi by less than a relative
tolerance.  Each phase is a TAO solve restricted to an index set of x (the load entries or
the E entries).  In joint mode each cycle is one TAO solve over all of x: a restart, from a
fresh Gauss-Newton H0 with a few load parameters.  Any PETSc -tao_* option applies to every
phase; the length of a phase is alternate_its (in joint mode -tao_max_it overrides it).  A phase also ends when its projected gradient has fallen
below PHASE_GTTOL times its value at the phase's start (TAO's gttol; -tao_gttol overrides).
A cycle whose last phase ended in a failed line search is no convergence, even below the
relative tolerance: the next cycle restarts from the Gauss-Newton start at that point (once; a
second failure in a row ends the run, not converged).

Each phase is a taoreg.inverse.phase.Phase (with PHASE_GTTOL), which also says how an E phase
starts BLMVM from the Gauss-Newton Hessian.  Material entries a refit holds at their initial
value (ParameterSpace.hold) stay there, and each history record of a refit names them
(`held`, `refit`: what a run resumed from its checkpoint holds again); a record of a load
selection's model names its walls and modes (`loads`) and where its check by fitting stands
(`check`: "fitting", "done"), for the same reason.
"""
import time
from dataclasses import dataclass

from petsc4py import PETSc

from ..errors import Alert, SolverError
from ..fem.solver import LAG_MAX_ITS, reason_name
from ..labels import check_flag, check_number, label_name
from .phase import GN_CONVERGED, Phase
from .selection import levels_record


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
    Newton from the last state), no bound with the linear one; 0: no bound.  galerkin: with
    a load model of few parameters and the linear material, the fits run on the Galerkin
    model of the full model's solutions, verified by the full model in rounds
    (taoreg.inverse.rounds, taoreg.fem.galerkin).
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
    galerkin: bool = True

    def __post_init__(self):
        set_ = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731 (frozen)
        set_("alternate", check_flag(self.alternate, "alternate", none=True))
        for name in ("alternate_its", "alternate_cycles", "lag_max_its"):
            set_(name, check_number(getattr(self, name), name, low=1, integer=True))
        for name in ("alternate_rtol", "rms_tol"):
            set_(name, check_number(getattr(self, name), name, low=0.0))
        set_("step_bound", check_number(self.step_bound, "step_bound", low=0.0, none=True))
        for name in ("lag_pc", "E_gauss_newton", "galerkin"):
            set_(name, check_flag(getattr(self, name), name))


# The step bound with a nonlinear forward model (OptimizerSettings.step_bound): the
# Gauss-Newton step of the linearization, taken whole, asked the neo-Hookean model for loads
# and moduli (E halved, loads doubled) whose equilibrium Newton could not reach from the last
# state, and every such trial point cost tens of Newton iterations before being rejected.
NONLINEAR_STEP_BOUND = 0.25
# A cycle made Phi worse when it rose by more than this (relative): below it, the rise is the
# rounding of solves to their tolerance (1e-12 was seen at convergence).
WORSE_RTOL = 1e-8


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
        self.alternate = alternate and self.params.n_E > len(self.params.held)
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
        self.galerkin_round = 0  # the Galerkin round running (taoreg.inverse.rounds; 0: the full model)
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
        failed_before = False  # the last cycle ended in a line-search failure below alternate_rtol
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
                if reason.startswith("DIVERGED_LS") and not failed_before and cycle < s.alternate_cycles:
                    # a line search that failed says nothing of convergence: restart once, from
                    # the Gauss-Newton H0 at this point (whose model, in joint mode, tells at no
                    # more than a gradient whether anything is left to gain)
                    failed_before = True
                    self.log(f"taoreg: restarting after the line-search failure (cycle {cycle + 1})")
                    continue
                self.converged = not reason.startswith("DIVERGED_LS")
                self.stop_reason = (f"cycle {cycle} improved the objective by {(start - end) / max(start, 1e-300):.2e}"
                                    f" (relative), below `alternate_rtol` {s.alternate_rtol:g}; "
                                    f"last TAO phase: {reason}")
                return self.stop_reason
            failed_before = False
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
            self._phases[name] = Phase(self, x, iset, name, max_it, joint)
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
                     adjoint_solves=problem.adjoint_solves, time_s=time.perf_counter() - self.t0,
                     round=self.galerkin_round)
        levels = problem.params.load_levels
        if levels:  # the load selection's walls and modes (what a resumed run fits with again)
            entry.update(loads=levels_record(levels))
        if problem.params.load_check:  # the selection's check by fitting: "fitting" or "done"
            entry.update(check=problem.params.load_check)
        if problem.params.held:  # a refit's (ParameterSpace.hold): what a resumed run holds again
            entry.update(held=[[k, why] for k, why in sorted(problem.params.held.items())],
                         refit=problem.params.refits)
        self.history.append(entry)
        Etxt = " ".join(f"{self._name(labels[r])}={E[r]:.4g}" for r in est)
        if len(problem.params.est_nu):
            nu = problem.forward.nu  # of the state just evaluated
            Etxt += "  nu " + " ".join(f"{self._name(labels[r])}={nu[r]:.3f}" for r in problem.params.est_nu)
        organs = " ".join(f"{self._name(k)}={v:.3f}" for k, v in rms.items())
        where = f"round {self.galerkin_round} " if self.galerkin_round else ""  # the Galerkin model's Phi
        self.log(f"taoreg: {phase:5s} {where}cycle {cycle:2d} it {its:3d}  Phi {phi:.4e} mm^2  "
                 f"RMS {total:.4f} mm ({organs})  E[kPa] {Etxt or '-'}  |g| {gnorm:.3e}  "
                 f"solves {problem.forward_solves}+{problem.adjoint_solves}")

    def _name(self, label):
        return label_name(label, self.names)
