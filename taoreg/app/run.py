"""Running a command-line program: its options checked, -help, and every error a user should
see turned into one line (collective: rank 0 says it; met by one rank: that rank says it
and stops the others, so that a job never hangs).  The values of PETSc's options are
checked before any work (taoreg.app.optionsdb).
"""
import sys
import traceback

from petsc4py import PETSc

from ..errors import SolverError, TaoregError
from ..parallel import print0, world
from .options import AppOptions, help_table, printable
from .optionsdb import PETSC_INPUT_ERRORS, check_petsc_options, refused, unused_petsc_options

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
            return print_help(comm, opts, petsc=want_help == "petsc")
        check_petsc_options(prefix)
        status = fn(comm, opts) or 0
        warn_unused(comm, prefix)
        return status
    except TaoregError as exc:
        if debug:
            traceback.print_exc()
        program = prefix.rstrip("_")
        message = printable(opts.render(exc.marked), None)  # a path may hold control characters
        if isinstance(exc, SolverError) and solver_hint:
            message += f" ({solver_hint})"
        if exc.collective or comm.size == 1:
            # every rank raises the same error: rank 0 says it once, all exit
            print0(comm, f"{program}: error: {message}", file=sys.stderr)
            return exc.exit_status
        # met by this rank alone: say it here, and stop the others (they may wait in a collective)
        print(f"{program}: error (rank {comm.rank}): {message}", file=sys.stderr, flush=True)
        comm.Abort(exc.exit_status)
    except PETSc.Error as exc:
        if exc.ierr not in PETSC_INPUT_ERRORS:
            raise
        # A bad value or type in the options database (-tao_max_it abc, -elast_ksp_type
        # bogus): PETSc's own reason, without its call stack.  Every rank reads the same
        # options, but may not fail at the same call: this rank ends the job.
        given = [(n, v) for n, v in PETSc.Options().getAll().items() if not n.startswith(prefix)]
        return stop_job(comm, f"{prefix.rstrip('_')}: error{{where}}: {refused(exc, given)}", 2)
    except KeyboardInterrupt:
        # SIGINT, from a terminal or a scheduler, may reach one rank only: the others would
        # wait in a collective for ever, so this rank ends the whole job.
        return stop_job(comm, f"{prefix.rstrip('_')}: interrupted{{where}}; the last checkpoint, if any, is "
                              f"intact (resume with -{prefix}restart)", INTERRUPTED)
    except Exception:
        # A bug or a failure on this rank only: say where, and stop every rank (no hang).
        traceback.print_exc()
        sys.stderr.flush()
        if comm.size > 1:
            comm.Abort(1)
        return 1


def stop_job(comm, line, status):
    """Print line on this rank ({where} in it: the rank, under MPI) and end the whole job
    with status (MPI_Abort on several ranks); returns status on one."""
    # replace, not format: the line may quote braces (a path, PETSc's reason)
    print(line.replace("{where}", f" (rank {comm.rank})" if comm.size > 1 else ""), file=sys.stderr, flush=True)
    if comm.size > 1:
        comm.Abort(status)
    return status


def warn_unused(comm, prefix):
    """A WARNING line for each PETSc option nothing read (-tao_max_itt): PETSc would ignore
    it without a word.  taoreg's own options are checked apart (AppOptions.check_known)."""
    for name in unused_petsc_options():
        print0(comm, f"{prefix.rstrip('_')}: WARNING: option {printable(name, None)} was not used by this run (misspelt, or for "
                     f"an object this run does not make)", file=sys.stderr)


# What -help says after the option table: where PETSc's options are, and the options every
# program takes.
HELP_TAIL = [
    "",
    "PETSc's options, under the prefixes of the objects a run makes (-elast_ the elasticity solver,",
    "-prescribed_ the systems with prescribed displacements, -tao_ the optimizer, -hyper_ the",
    "neo-Hookean Newton solver, -part_ the partitioner): {program} -help petsc",
    "  -options_file FILE   read options from FILE (one a line, # comments; may be repeated)",
    "  -version             print the versions of taoreg, petsc4py and Python",
    "  -help                this list ({program} -help petsc: PETSc's options)"]


def print_help(comm, opts, petsc=False):
    """The option table, grouped by job, then where PETSc's options are and the options every
    program takes; petsc (`-help petsc`): the options of the PETSc objects a run creates."""
    name = opts.prefix.rstrip("_")
    program = "python -m " + (name if name == "taoreg" else f"taoreg.{name}")
    if not petsc:
        print0(comm, help_table(opts.table, opts.prefix))
        print0(comm, "\n".join(HELP_TAIL).format(program=program))
        return 0
    print0(comm, "PETSc options of the objects created (elasticity solver, partitioner, optimizer):")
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
