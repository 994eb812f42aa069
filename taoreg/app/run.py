"""Running a command-line program: its options checked, -help, and every error a user should
see turned into one line (collective: rank 0 says it; met by one rank: that rank says it
and stops the others, so that a job never hangs)."""
import sys
import traceback

from petsc4py import PETSc

from ..errors import SolverError, TaoregError
from ..parallel import print0, world
from .options import AppOptions, help_table

INTERRUPTED = 130  # the shell's status for a process ended by SIGINT (128 + 2)


def run_app(fn, table, prefix, want_help=False, solver_hint=None):
    """Run fn(comm, opts) with the errors a user should see turned into one clear line.

    solver_hint: what to try when the elasticity solver fails, added to its errors.
    Returns the exit status: 0, or the error's (2 bad input, 3 solver trouble, 1 a bug,
    130 interrupted: on several ranks the interrupted one aborts the job)."""
    comm = world()
    opts = AppOptions(table, prefix)
    debug = False
    try:
        opts.check_known()
        debug = "debug" in table and opts["debug"]  # read: an option given is an option used
        if want_help:
            return print_help(comm, opts)
        return fn(comm, opts) or 0
    except TaoregError as exc:
        if debug:
            traceback.print_exc()
        program = prefix.rstrip("_")
        message = opts.render(exc.marked)
        if isinstance(exc, SolverError) and solver_hint:
            message += f" ({solver_hint})"
        if exc.collective or comm.size == 1:
            # every rank raises the same error: rank 0 says it once, all exit
            print0(comm, f"{program}: error: {message}", file=sys.stderr)
            return exc.exit_status
        # met by this rank alone: say it here, and stop the others (they may wait in a collective)
        print(f"{program}: error (rank {comm.rank}): {message}", file=sys.stderr, flush=True)
        comm.Abort(exc.exit_status)
    except KeyboardInterrupt:
        # SIGINT, from a terminal or a scheduler, may reach one rank only: the others would
        # wait in a collective for ever, so this rank ends the whole job.
        where = f" (rank {comm.rank})" if comm.size > 1 else ""
        print(f"{prefix.rstrip('_')}: interrupted{where}; the last checkpoint, if any, is intact "
              f"(resume with -{prefix}restart)", file=sys.stderr, flush=True)
        if comm.size > 1:
            comm.Abort(INTERRUPTED)
        return INTERRUPTED
    except Exception:
        # A bug or a failure on this rank only: say where, and stop every rank (no hang).
        traceback.print_exc()
        sys.stderr.flush()
        if comm.size > 1:
            comm.Abort(1)
        return 1


def print_help(comm, opts):
    """The option table, then the options of the PETSc objects a run creates."""
    print0(comm, help_table(opts.table, opts.prefix))
    print0(comm, "\nPETSc options of the objects created (elasticity solver, partitioner, optimizer):")
    # Creating the objects with -help set makes PETSc list their options.
    PETSc.Options().setValue("help", None)
    ksp = PETSc.KSP().create()
    ksp.setOptionsPrefix("elast_")
    ksp.setType("cg")
    ksp.getPC().setType("gamg")
    ksp.setFromOptions()
    part = PETSc.MatPartitioning().create()
    part.setOptionsPrefix("part_")
    part.setFromOptions()
    tao = PETSc.TAO().create()
    tao.setType(PETSc.TAO.Type.BLMVM)
    tao.setFromOptions()
    for o in (ksp, part, tao):
        o.destroy()
    return 0
