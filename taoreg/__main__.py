"""python -m taoreg -options_file run.opts"""
import sys


def _main():
    import petsc4py

    # taoreg prints its own option table before PETSc's, so -help reaches PETSc later.
    help_flags = ("-help", "--help", "-h")
    argv = [a for a in sys.argv if a not in help_flags]
    petsc4py.init(argv)
    from .driver import main

    return main(want_help=len(argv) != len(sys.argv))


if __name__ == "__main__":
    sys.exit(_main())
