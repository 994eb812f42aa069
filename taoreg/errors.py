"""Errors that end a taoreg run with a clear one-line message instead of a traceback.

An error is collective when every rank raises it (an option, an input read on rank 0 and
broadcast, a diverged solve): rank 0 says it once and every rank exits.  Any other error
met by one rank alone is printed by that rank, which then stops every rank (MPI_Abort), so
that no rank waits forever for the others.

Messages name the parameters they are about as the library calls them, marked with
backquotes: "`E0`: -1 for label 2 is out of range".  str() of an error shows them plainly
("E0: ..."); the command line (taoreg.app) shows them as the options that set them.
Progress lines and stop reasons use the same marks (see plain()).
"""
import re

# A parameter name in a message: an identifier in backquotes.
PARAMETER = re.compile(r"`([A-Za-z_][A-Za-z0-9_]*)`")


def printable(text, limit=60):
    """Text safe to show on one line: control characters (a newline, an ESC a terminal would
    obey) escaped, long values cut (limit None: kept whole)."""
    out = "".join(c if c.isprintable() else c.encode("unicode_escape").decode("ascii") for c in str(text))
    return out if limit is None or len(out) <= limit else out[:limit] + "..."


def plain(text):
    """The text with its parameter marks removed: "`rms_tol`" -> "rms_tol"."""
    return PARAMETER.sub(r"\1", str(text))


class TaoregError(Exception):
    """Base class: the message is meant for the user, on one line.

    `marked` keeps the message with its parameter marks, for the command line to show them
    as option names; str() is the plain text.
    """

    exit_status = 1

    def __init__(self, message, collective=False):
        super().__init__(plain(message))
        self.marked = str(message)
        self.collective = collective


class InputError(TaoregError):
    """Bad input: a file, a parameter, or a model that cannot be simulated. Exit status 2."""

    exit_status = 2


class SolverError(TaoregError):
    """A linear or nonlinear solver failed; the message names the reason and the options to try."""

    exit_status = 3


class NoEquilibrium(SolverError):
    """The nonlinear state equation found no equilibrium for these parameters (loads beyond
    what the material carries): an optimizer's trial point to back off from, not a failure
    of the run."""


class Alert(str):
    """A console line that must be seen: a warning, or why a run stopped early or failed.

    The library passes it to its log callback as it does progress lines (it is a str, so a
    callback that keeps text keeps it); the command line prints it on stderr, also when
    told to be quiet, which hides only progress lines."""


def everywhere(exc):
    """Mark an error as raised on every rank (collective) and return it."""
    exc.collective = True
    return exc
