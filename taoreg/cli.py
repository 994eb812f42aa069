"""Start-up shared by the entry points (taoreg, taoreg.phantom, taoreg.compare).

petsc4py.init() comes before anything imports PETSc.  -help is held back from PETSc so that
the application's own option table can be printed before PETSc's.
"""
import sys

HELP_FLAGS = ("-help", "--help", "-h")


def init_petsc(argv=None):
    """Initialize PETSc from the command line; returns True when -help was asked for."""
    import petsc4py

    argv = list(sys.argv if argv is None else argv)
    kept = [a for a in argv if a not in HELP_FLAGS]
    petsc4py.init(kept)
    return len(kept) != len(argv)
