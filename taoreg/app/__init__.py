"""The command line of taoreg (`python -m taoreg -options_file run.opts`): start-up, the option
table and its parsing, the modes, checkpoints, and one-line errors.  Only this package knows
the options; the numerical packages name their own parameters, which it maps to options.

Nothing here imports PETSc at import time: the entry points initialize PETSc from the
command line first (startup.init_petsc)."""


def main(want_help=False):
    """taoreg's command line; returns the exit status.  Its console is recorded for the
    taoreg.log the results include (app.console)."""
    from .console import recording
    from .modes import SOLVER_HINT, dispatch
    from .run import run_app
    from .table import OPTIONS, PREFIX

    with recording():
        return run_app(dispatch, OPTIONS, PREFIX, want_help=want_help, solver_hint=SOLVER_HINT)
