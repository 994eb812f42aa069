"""python -m tests.helpers.faults FAULT ARGS...: taoreg's command line (ARGS) with a failure
injected into the elasticity solver by monkeypatching, for the reliability tests.

FAULT is diverge:N (the N-th solve of every ElasticSolver diverges, on every rank: a
collective SolverError), rank:R:N (rank R alone fails at its N-th solve) or sigint:R:N
(rank R sends itself SIGINT at its N-th solve, as a scheduler that signals one rank does).
"""
import os
import signal
import sys


def inject(fault):
    """Patch ElasticSolver.solve so that it fails as `fault` says."""
    from taoreg.errors import SolverError, TaoregError
    from taoreg.fem.solver import ElasticSolver

    kind, *numbers = fault.split(":")
    numbers = [int(n) for n in numbers]
    real = ElasticSolver.solve

    def solve(self, b, x, what="forward", coefficients=None):
        self.fault_attempts = getattr(self, "fault_attempts", 0) + 1
        n = self.fault_attempts
        if kind == "diverge" and n == numbers[0]:
            raise SolverError(f"the elasticity solve diverged: DIVERGED_INJECTED at solve {n} (injected)",
                              collective=True)
        if kind == "rank" and self.ksp.getComm().getRank() == numbers[0] and n == numbers[1]:
            raise TaoregError(f"injected failure at solve {n} on this rank only")
        if kind == "sigint" and self.ksp.getComm().getRank() == numbers[0] and n == numbers[1]:
            os.kill(os.getpid(), signal.SIGINT)  # Python raises KeyboardInterrupt at its next step
        return real(self, b, x, what, coefficients)

    ElasticSolver.solve = solve


def main(argv):
    from taoreg.app.startup import init_petsc

    fault, args = argv[1], [argv[0]] + argv[2:]
    want_help = init_petsc(args)
    inject(fault)
    from taoreg.app import main as taoreg

    return taoreg(want_help=want_help)


if __name__ == "__main__":
    sys.exit(main(sys.argv))
