"""python -m taoreg -options_file run.opts"""
import sys


def _main():
    from .app.startup import init_petsc

    want_help = init_petsc(sys.argv)  # before anything imports PETSc
    from .app import main

    return main(want_help=want_help)


if __name__ == "__main__":
    sys.exit(_main())
