"""The elasticity solver: one KSP for forward and adjoint solves (K is symmetric).

Either a Cholesky factorization (direct=True: CHOLMOD in serial, MUMPS in parallel) or CG +
GAMG with the six rigid-body modes as near-null space, to a tight relative tolerance
(gradients are checked against finite differences, which needs accurate solves).  These
are programmatic defaults: the KSP then reads the options under its prefix (default
"elast_": -elast_ksp_type, -elast_pc_type, ...).  The preconditioner or factorization is
rebuilt only when K changes, i.e. when E changes, and through a lagged phase (lag) only when
the old one would need more than lag_max_its CG iterations.  TangentSolver: the solver of a
finite-strain model's tangent (GMRES preconditioned by a factor of an earlier tangent).
"""
import math
import time

import numpy as np
from petsc4py import PETSc

from ..errors import SolverError

DEFAULT_RTOL = 1e-10
# A lagged factor is kept while CG needs at most this many iterations with it: each E is
# solved twice (forward, adjoint), and a refactorization costs as much as a few tens of CG
# iterations with an old factor (the measurements that chose 15 are in the README).
LAG_MAX_ITS = 15
TANGENT_MAX_IT = 300  # TangentSolver's, of the adjoint and sensitivity solves (with GAMG they may need more)
# The forward model factors K when the factor's predicted memory fits this share of the
# machine's RAM, and solves by CG + GAMG beyond (README, Performance): a factor grows as
# about N^(4/3) and needs several times GAMG's memory, but solves in one step.
FACTOR_MEMORY_SHARE = 0.5
# The factor's memory, fitted to CHOLMOD's on the forward benchmark's meshes (peak RSS over
# GAMG's, docs/benchmarks/forward.md: 0.46 GB at 61,791 dofs, 4.0 GB at 277,587):
# bytes = FACTOR_BYTES_PER_DOF n (n / FACTOR_REFERENCE_DOFS)^FACTOR_FILL_EXPONENT.
FACTOR_BYTES_PER_DOF = 7.5e3
FACTOR_REFERENCE_DOFS = 61791
FACTOR_FILL_EXPONENT = 0.43  # nested dissection's nnz(L) ~ n^(4/3) in 3-D; the fit gives n^1.43
MUMPS_MEMORY_RATIO = 1.45  # MUMPS on 2 ranks over CHOLMOD on 1, all ranks together (same tables)

MUMPS_WORKSPACE_PERCENT = 100  # ICNTL(14), see _mumps_workspace


def predicted_factor_bytes(n_dofs, ranks=1):
    """The predicted memory (bytes, all ranks) of a Cholesky factor of K with n_dofs rows:
    CHOLMOD's on 1 rank, MUMPS's on more (see FACTOR_BYTES_PER_DOF)."""
    n = float(n_dofs)
    b = FACTOR_BYTES_PER_DOF * n * (n / FACTOR_REFERENCE_DOFS) ** FACTOR_FILL_EXPONENT
    return b * (MUMPS_MEMORY_RATIO if ranks > 1 else 1.0)


def machine_memory(comm):
    """Collective: the RAM (bytes) of the machines the ranks of comm run on, each counted once
    (a container's memory limit, when lower, is its RAM)."""
    import os
    import socket

    try:
        ram = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        ram = 0
    # a container's memory limit (cgroup v2, then v1) bounds what the process may use
    for limit in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            with open(limit) as fh:
                text = fh.read().strip()
        except OSError:
            continue
        if text.isdigit() and 0 < int(text) < (ram or float("inf")):
            ram = int(text)
        break
    hosts = dict(comm.allgather((socket.gethostname(), int(ram))))
    return int(sum(hosts.values()))


def choose_direct(comm, n_dofs, share=FACTOR_MEMORY_SHARE, max_tets=None, n_tets=None):
    """Collective: whether to factor K (True) or solve by CG + GAMG, and why (one line).

    A factor when its predicted memory (predicted_factor_bytes) is at most `share` of the
    machines' RAM; with max_tets given, a factor up to that many tetrahedra instead (the
    user's choice, whatever the memory)."""
    if max_tets is not None:
        direct = n_tets <= max_tets
        return direct, f"{'factor' if direct else 'CG + GAMG'}: {n_tets} tetrahedra, `direct_max_tets` {max_tets}"
    predicted = predicted_factor_bytes(n_dofs, comm.size)
    ram = machine_memory(comm)
    direct = ram > 0 and predicted <= share * ram
    return direct, (f"{'factor' if direct else 'CG + GAMG'}: the factor's predicted {predicted / 1e9:.2g} GB "
                    f"{'fits' if direct else 'exceeds'} {share:g} of the {ram / 1e9:.3g} GB of RAM")


def reason_name(kind, value):
    """The name of a PETSc enumeration value, e.g. reason_name(PETSc.KSP.ConvergedReason, -3)
    is 'DIVERGED_ITS' (KSP and TAO converged reasons)."""
    for name in dir(kind):
        if not name.startswith("_") and getattr(kind, name) == value:
            return name
    return str(value)


class ElasticSolver:
    """One PETSc KSP on K, for the forward, adjoint and sensitivity solves, with the rule
    that decides when its factorization or preconditioner is rebuilt (see lag)."""

    def __init__(self, K, owned_coords, prefix="elast_", direct=False, warm_start=True, indefinite=False):
        """K: the assembled matrix; owned_coords: (n_owned, 3) coordinates of this rank's nodes;
        direct: default to a Cholesky factorization rather than CG + GAMG (indefinite: K
        may be symmetric indefinite, so MUMPS's LDL^T also in serial); warm_start: an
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
            pc.setFactorSolverType("cholmod" if serial and not indefinite and PETSc.Sys.hasExternalPackage("suitesparse")
                                   else "mumps")
        else:
            ksp.setType(PETSc.KSP.Type.CG)
            ksp.getPC().setType(PETSc.PC.Type.GAMG)
            if K.getComm().getSize() > 1:
                _memory_lean_galerkin_products()
        ksp.setTolerances(rtol=DEFAULT_RTOL, atol=1e-50, max_it=5000)
        ksp.setNormType(PETSc.KSP.NormType.UNPRECONDITIONED)
        self.warm_start = warm_start
        if warm_start and not direct:
            ksp.setInitialGuessNonzero(True)
        ksp.setFromOptions()
        if ksp.getType() == PETSc.KSP.Type.PREONLY:
            ksp.setInitialGuessNonzero(False)  # PETSc refuses a guess for a direct solve
        _mumps_workspace(ksp.getPC(), prefix)
        self.ksp = ksp
        self._lagging = None
        self._built_for = None  # the coefficients (E) the current preconditioner was built for
        self.lag_max_its = LAG_MAX_ITS
        self.rebuilds = 0
        self.retries = 0  # lagged solves that diverged and were solved again (see solve)
        self.solves = 0
        self.iterations = 0
        self.seconds = 0.0
        self.setup_seconds = 0.0

    def solve(self, b, x, what="forward", coefficients=None):
        """Solve K x = b.  A diverged solve raises SolverError naming the reason and the options.

        coefficients: c of K = sum_p c_p K_p over positive semi-definite parts (E per region,
        or Stiffness.coefficients), which lets a lagged factorization decide whether it
        still serves (refactor_needed)."""
        lagged = self._lagging is not None
        if coefficients is not None:
            coefficients = np.asarray(coefficients, dtype=np.float64)
            if lagged:
                self._rebuild_if_needed(coefficients)
            elif not self._built_for_equals(coefficients):
                self._set_up(coefficients)  # here, so that its time is counted apart from the solves
        its, reason = self._solve(b, x)
        if reason < 0 and lagged:
            # A lagged solve starts from the previous solution with the factor of an earlier
            # K.  When E has jumped, the start's residual can exceed ||b|| by PETSc's dtol
            # (DIVERGED_DTOL after 0 iterations, seen in the adjoint of a joint phase): one
            # retry from zero with the factor of the current K, which is an exact solve.
            x.zeroEntries()
            if coefficients is not None:
                self._refactor(coefficients)
            more, reason = self._solve(b, x)
            its += more
            self.retries += 1
        if reason < 0:
            name = reason_name(PETSc.KSP.ConvergedReason, reason) + self._factor_failure()
            raise SolverError(
                f"the elasticity solve ({what}) diverged: {name} after {its} iterations; "
                f"check -{self.prefix}ksp_type, -{self.prefix}pc_type, -{self.prefix}ksp_rtol, "
                f"-{self.prefix}ksp_max_it", collective=True)  # PETSc's converged reason is the same on every rank
        return its

    def _solve(self, b, x):
        """One KSP solve, counted; its iterations and PETSc's converged reason."""
        t0 = time.perf_counter()
        self.ksp.solve(b, x)
        self.seconds += time.perf_counter() - t0
        self.solves += 1
        its = self.ksp.getIterationNumber()
        self.iterations += its
        return its, self.ksp.getConvergedReason()

    def _factor_failure(self):
        """What MUMPS said when a factorization failed (its INFOG(1) and INFOG(2), the same
        on every rank; see the MUMPS manual), '' otherwise."""
        pc = self.ksp.getPC()
        try:
            if pc.getType() in (PETSc.PC.Type.CHOLESKY, PETSc.PC.Type.LU) and pc.getFactorSolverType() == "mumps":
                F = pc.getFactorMatrix()
                return f" (MUMPS INFOG(1) = {F.getMumpsInfog(1)}, INFOG(2) = {F.getMumpsInfog(2)})"
        except PETSc.Error:
            pass
        return ""

    def lag(self, on, max_its=None):
        """Keep the current preconditioner or factorization while K changes (through an E
        phase, where each evaluation has a new E): the solves become CG preconditioned by it,
        which for a factor of a nearby K converges in a few iterations instead of a new
        factorization.  Off again, the next solve rebuilds it for the current K."""
        ksp = self.ksp
        if max_its is not None:
            self.lag_max_its = max_its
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

    def _rebuild_if_needed(self, coefficients):
        """Through a lagged phase: refactor when the factor of an earlier K would need more
        than lag_max_its CG iterations for the current one (see refactor_needed).  Only for a
        factorization: an iterative preconditioner is kept."""
        if self.ksp.getPC().getType() not in (PETSc.PC.Type.CHOLESKY, PETSc.PC.Type.LU):
            return
        if self._built_for_equals(coefficients):
            return
        if refactor_needed(self._built_for, coefficients, self.ksp.getTolerances()[0], self.lag_max_its):
            self._refactor(coefficients)

    def refresh(self, coefficients):
        """Inside a lagged phase, refactor for K(coefficients) unless the factor is already
        its: before a batch of solves with one K (the Gauss-Newton matrix's sensitivities),
        where one factorization costs less than their CG iterations with an older factor."""
        coefficients = np.asarray(coefficients, dtype=np.float64)
        if self._lagging is None or self._built_for_equals(coefficients):
            return False
        if self.ksp.getPC().getType() not in (PETSc.PC.Type.CHOLESKY, PETSc.PC.Type.LU):
            return False
        self._refactor(coefficients)
        return True

    def _refactor(self, coefficients):
        """Rebuild the preconditioner for K(coefficients) inside a lagged phase (which
        otherwise keeps it: PCSetReusePreconditioner)."""
        pc = self.ksp.getPC()
        pc.setReusePreconditioner(False)
        self._set_up(coefficients)
        pc.setReusePreconditioner(True)

    def _built_for_equals(self, coefficients):
        b = self._built_for
        return b is not None and len(b) == len(coefficients) and np.array_equal(b, coefficients)

    def _set_up(self, coefficients):
        t0 = time.perf_counter()
        self.ksp.setUp()  # the first time; later it returns at once and leaves the PC alone
        self.ksp.getPC().setUp()  # which rebuilds when K changed (unless reuse is set)
        self.setup_seconds += time.perf_counter() - t0
        self._built_for = coefficients.copy()
        self.rebuilds += 1

    def destroy(self):
        self.ksp.destroy()
        self.nullspace.destroy()


class TangentSolver(ElasticSolver):
    """The solver of the tangent T: GMRES on T preconditioned by a factorization (or GAMG)
    of P, the tangent at the last converged state (K(E) at first).  A Newton step costs an
    assembly and a few Krylov iterations, not a factorization; the adjoint and sensitivity
    solves at the converged state, one factorization and an iteration each.  The factor is
    MUMPS's LDL^T, and GMRES (right-preconditioned: the residual is T's), as the tangent
    need not be positive definite (dead loads past a limit point)."""

    def __init__(self, T, K, owned_coords, prefix="elast_", direct=False):
        super().__init__(K, owned_coords, prefix, direct, indefinite=True)
        self.ksp.setOperators(T, K)
        self.krylov()

    def krylov(self):
        """GMRES on T whatever -elast_ksp_type says (again after any setFromOptions: a
        factor of P alone is no solve of T)."""
        ksp = self.ksp
        if ksp.getType() in (PETSc.KSP.Type.PREONLY, PETSc.KSP.Type.CG):
            ksp.setType(PETSc.KSP.Type.GMRES)  # T is not K: a factor of K alone is no solve of T
            ksp.setGMRESRestart(100)
        ksp.setPCSide(PETSc.PC.Side.RIGHT)
        # the adjoint's and sensitivities' bound; a Newton step's is lower (hyperelastic's NEWTON_KSP_MAX_IT,
        # set around each Newton solve): there more iterations mean a state far from the
        # factor's, better met by a new factor than by iterating on
        ksp.setTolerances(max_it=TANGENT_MAX_IT)
        ksp.setNormType(PETSc.KSP.NormType.UNPRECONDITIONED)
        ksp.setInitialGuessNonzero(False)

    def lag(self, on, max_its=None):
        return None  # the optimizer's lagging is for K's factor; this one follows the states


def _mumps_workspace(pc, prefix):
    """Give a MUMPS factorization more working space than its analysis estimates, unless
    -{prefix}mat_mumps_icntl_14 says otherwise.

    In parallel, the symmetric indefinite pivoting delays pivots that the analysis did not
    foresee, and MUMPS's default 20% extra (ICNTL(14)) was seen to run out on 2 ranks
    (INFOG(1) = -9) on meshes of a few thousand nodes; 100% costs memory only in the
    factor's work array."""
    if pc.getType() not in (PETSc.PC.Type.CHOLESKY, PETSc.PC.Type.LU) or pc.getFactorSolverType() != "mumps":
        return
    if PETSc.Options().hasName(f"-{prefix}mat_mumps_icntl_14"):
        return
    pc.setFactorSetUpSolverType()
    pc.getFactorMatrix().setMumpsIcntl(14, MUMPS_WORKSPACE_PERCENT)


def _memory_lean_galerkin_products():
    """GAMG's coarse operators P^T A P on more than one rank by PETSc's "allatonce" product
    (-matptap_via, a global option: the products are new matrices without a prefix), unless
    the user chose one.  The default "scalable" product keeps intermediate matrices for
    the next set-up, which on 2 ranks raised the peak memory by a third; the price of
    "allatonce" is a slower set-up (README, Performance).  GAMG is the default only on
    meshes too big for a factor, where memory is what matters; a user with memory to spare
    gives -matptap_via scalable."""
    db = PETSc.Options()
    if not db.hasName("matptap_via"):
        db.setValue("matptap_via", "allatonce")


def refactor_needed(built_for, coefficients, rtol, max_its):
    """Whether to refactor K(coefficients) rather than precondition CG with the factor of
    K(built_for): when CG would need more than max_its iterations.

    For K = sum_r E_r K_r with every K_r semi-definite, the eigenvalues of
    K(E_old)^-1 K(E_new) lie between the smallest and the largest E_new,r / E_old,r (a
    Rayleigh quotient is a weighted mean of them; the rows of fixed dofs keep ratio 1), which
    bounds the iterations.  The rule depends on E only, never on timings, so that a run is
    reproducible.  Without a factor yet, or coefficients of another length, it rebuilds."""
    if built_for is None or len(built_for) != len(coefficients):
        return True
    old, new = np.asarray(built_for, dtype=float), np.asarray(coefficients, dtype=float)
    zero = old == 0.0  # a lambda part at nu = 0
    if np.any(new[zero] != 0.0) or np.any(new[~zero] == 0.0):
        return True
    ratio = np.append(new[~zero] / old[~zero], 1.0)
    return cg_iterations(ratio.max() / ratio.min(), rtol) > max_its


def cg_iterations(kappa, rtol):
    """CG iterations to reduce the error by rtol on an operator of condition number kappa
    (the classical bound 2 ((sqrt(kappa) - 1) / (sqrt(kappa) + 1))^k <= rtol)."""
    if kappa <= 1.0 + 1e-12:
        return 1
    q = (math.sqrt(kappa) - 1.0) / (math.sqrt(kappa) + 1.0)
    return max(1, math.ceil(math.log(rtol / 2.0) / math.log(q)))
