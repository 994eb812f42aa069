"""Errors that end a taoreg run with a clear one-line message instead of a traceback."""


class TaoregError(Exception):
    """Base class: the message is meant for the user, on one line."""

    exit_status = 1


class InputError(TaoregError):
    """Bad input: a file, an option, or a model that cannot be simulated. Exit status 2."""

    exit_status = 2


class SolverError(TaoregError):
    """A linear or nonlinear solver failed; the message names the reason and the options to try."""

    exit_status = 3
