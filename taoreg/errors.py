"""Errors that end a taoreg run with a clear one-line message instead of a traceback.

An error is collective when every rank raises it (an option, an input read on rank 0 and
broadcast, a diverged solve): rank 0 says it once and every rank exits.  Any other error
met by one rank alone is printed by that rank, which then stops every rank (MPI_Abort), so
that no rank waits forever for the others.
"""


class TaoregError(Exception):
    """Base class: the message is meant for the user, on one line."""

    exit_status = 1

    def __init__(self, message, collective=False):
        super().__init__(message)
        self.collective = collective


class InputError(TaoregError):
    """Bad input: a file, an option, or a model that cannot be simulated. Exit status 2."""

    exit_status = 2


class SolverError(TaoregError):
    """A linear or nonlinear solver failed; the message names the reason and the options to try."""

    exit_status = 3


def everywhere(exc):
    """Mark an error as raised on every rank (collective) and return it."""
    exc.collective = True
    return exc
