"""The elasticity solver: one KSP for forward and adjoint solves (K is symmetric).

Default CG + GAMG with the six rigid-body modes as near-null space, to a tight relative
tolerance (gradients are checked against finite differences, which needs accurate
solves).  Everything can be changed under the solver's prefix, e.g. -elast_ksp_type,
-elast_pc_type; options/direct.opts selects a Cholesky factorization.  The
preconditioner or factorization is rebuilt only when K changes, i.e. when E changes.
"""
import os
import time

from petsc4py import PETSc

from .errors import SolverError, TaoregError

DEFAULT_RTOL = 1e-10


class ElasticSolver:
    def __init__(self, K, owned_coords, prefix="elast_", direct=False, warm_start=True):
        """K: the assembled matrix; owned_coords: (n_owned, 3) coordinates of this rank's nodes;
        direct: default to a Cholesky factorization rather than CG + GAMG; warm_start: an
        iterative solve starts from the solution vector's current values (the previous
        solution, in a registration), not from zero."""
        self.prefix = prefix
        coords = K.createVecRight()
        coords.setBlockSize(3)
        coords.getArray()[:] = owned_coords.ravel()
        self.nullspace = PETSc.NullSpace().createRigidBody(coords)
        coords.destroy()
        K.setNearNullSpace(self.nullspace)

        ksp = PETSc.KSP().create(comm=K.getComm())
        ksp.setOptionsPrefix(prefix)
        ksp.setOperators(K)
        if direct:
            ksp.setType(PETSc.KSP.Type.PREONLY)
            pc = ksp.getPC()
            pc.setType(PETSc.PC.Type.CHOLESKY)
            serial = K.getComm().getSize() == 1
            pc.setFactorSolverType("cholmod" if serial and PETSc.Sys.hasExternalPackage("suitesparse")
                                   else "mumps")
        else:
            ksp.setType(PETSc.KSP.Type.CG)
            ksp.getPC().setType(PETSc.PC.Type.GAMG)
        ksp.setTolerances(rtol=DEFAULT_RTOL, atol=1e-50, max_it=5000)
        ksp.setNormType(PETSc.KSP.NormType.UNPRECONDITIONED)
        self.warm_start = warm_start
        if warm_start and not direct:
            ksp.setInitialGuessNonzero(True)
        ksp.setFromOptions()
        if ksp.getType() == PETSc.KSP.Type.PREONLY:
            ksp.setInitialGuessNonzero(False)  # PETSc refuses a guess for a direct solve
        self.ksp = ksp
        self._lagging = None
        self.solves = 0
        self.attempts = 0
        self.iterations = 0
        self.seconds = 0.0
        self.setup_seconds = 0.0

    def solve(self, b, x, what="forward"):
        """Solve K x = b.  A diverged solve raises SolverError naming the reason and the options."""
        self.attempts += 1
        _injected_fault(self.attempts, self.ksp.getComm().getRank())
        t0 = time.perf_counter()
        self.ksp.solve(b, x)
        self.seconds += time.perf_counter() - t0
        self.solves += 1
        its = self.ksp.getIterationNumber()
        self.iterations += its
        reason = self.ksp.getConvergedReason()
        if reason < 0:
            name = _reason_name(reason)
            raise SolverError(
                f"the elasticity solve ({what}) diverged: {name} after {its} iterations; "
                f"check -{self.prefix}ksp_type, -{self.prefix}pc_type, -{self.prefix}ksp_rtol, "
                f"-{self.prefix}ksp_max_it (or try -options_file options/direct.opts)",
                collective=True)  # PETSc's converged reason is the same on every rank
        return its

    def lag(self, on):
        """Keep the current preconditioner or factorization while K changes (through an E
        phase, where each evaluation has a new E): the solves become CG preconditioned by it,
        which for a factor of a nearby K converges in a few iterations instead of a new
        factorization.  Off again, the next solve rebuilds it for the current K."""
        ksp = self.ksp
        if on and self._lagging is None:
            self._lagging = (ksp.getType(), ksp.getInitialGuessNonzero())
            if ksp.getType() == PETSc.KSP.Type.PREONLY:
                ksp.setType(PETSc.KSP.Type.CG)
                ksp.setNormType(PETSc.KSP.NormType.UNPRECONDITIONED)
            ksp.setInitialGuessNonzero(self.warm_start)
            ksp.getPC().setReusePreconditioner(True)
        elif not on and self._lagging is not None:
            kind, guess = self._lagging
            self._lagging = None
            ksp.getPC().setReusePreconditioner(False)
            ksp.setInitialGuessNonzero(False)
            ksp.setType(kind)
            ksp.setInitialGuessNonzero(guess)

    def destroy(self):
        self.ksp.destroy()
        self.nullspace.destroy()


def _injected_fault(n, rank):
    """Test hook (the reliability tests): TAOREG_FAULT=diverge:N makes the N-th solve of every
    solver diverge; TAOREG_FAULT=rank:R:N makes rank R alone fail at its N-th solve."""
    fault = os.environ.get("TAOREG_FAULT")
    if not fault:
        return
    parts = fault.split(":")
    if parts[0] == "diverge" and n == int(parts[1]):
        raise SolverError(f"the elasticity solve diverged: DIVERGED_INJECTED at solve {n} (TAOREG_FAULT)",
                          collective=True)
    if parts[0] == "rank" and rank == int(parts[1]) and n == int(parts[2]):
        raise TaoregError(f"injected failure at solve {n} on this rank only (TAOREG_FAULT)")


def _reason_name(reason):
    for name in dir(PETSc.KSP.ConvergedReason):
        if not name.startswith("_") and getattr(PETSc.KSP.ConvergedReason, name) == reason:
            return name
    return str(reason)
