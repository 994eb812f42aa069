"""Running a command-line program: its options checked, -help, and every error a user should
see turned into one line (collective: rank 0 says it; met by one rank: that rank says it
and stops the others, so that a job never hangs).

The values of PETSc's options are checked before any work (check_petsc_options): the PETSc
objects a run makes are made once with the options given, on a scratch copy of the options
database, and a value PETSc refuses there (-elast_ksp_rtol abc) ends the run at once, also
when the run itself would never have read it (a direct solve reads no -elast_ksp_rtol).
"""
import re
import sys
import traceback

from petsc4py import PETSc

from ..errors import InputError, SolverError, TaoregError
from ..parallel import print0, world
from .options import AppOptions, help_table, printable

INTERRUPTED = 130  # the shell's status for a process ended by SIGINT (128 + 2)
# PETSc's error codes for a bad option: no support (56), wrong argument (62), out of range
# (63), not one of the choices (83), unknown type (86), no such factorization package (92).
PETSC_INPUT_ERRORS = (56, 62, 63, 83, 86, 92)
# The objects a run makes, as (prefix, KSP type, PC type) for the solvers: the elasticity
# solver and the solver of prescribed displacements, iterative or direct (fem.solver).
SOLVERS = [(prefix, ksp, pc) for prefix in ("elast_", "prescribed_")
           for ksp, pc in (("cg", "gamg"), ("preonly", "cholesky"))]


def petsc_reason(exc):
    """PETSc's last line of explanation in a petsc4py error ('error code 86' and then its
    call stack, one '[rank] function() at file:line' per frame, and the messages)."""
    lines = [l.split("]", 1)[-1].strip() for l in str(exc).splitlines()[1:]]
    said = [l for l in lines if l and "() at " not in l]
    return said[-1] if said else str(exc).splitlines()[0]


def blame(reason, options):
    """' (-elast_ksp_rtol abc)': the options [(name, value)] whose value PETSc's reason quotes."""
    named = [f"-{name} {value}" for name, value in options
             if value and re.search(rf"(?<![\w.-]){re.escape(value)}(?![\w.-])", reason)]
    return f" ({', '.join(named)})" if 0 < len(named) <= 3 else ""


def refused(exc, options):
    """The message of a PETSc error over the options given: its reason, and the option."""
    reason = petsc_reason(exc)
    return f"PETSc refused an option: {printable(reason, None)}{printable(blame(reason, options), None)}"


def check_petsc_options(prefix):
    """Refuse, before any work, a value PETSc refuses in an option of an object the run makes
    (KSP, PC, TAO, SNES, MatPartitioning: see the module's docstring), with PETSc's reason and
    the option on one line (collective: every rank has the same options).  Options under the
    application's prefix are its own (AppOptions); an object's options read only at its
    set-up (the levels of GAMG, MUMPS's) are checked when the run reads them."""
    from .startup import options_left, scratch_options

    # (-help in an options file would make the scratch objects print their help too)
    left = [(n, v) for n, v in options_left() or () if not n.lower().startswith(prefix.lower()) and n != "help"]
    if not left:
        return
    made = []
    with scratch_options(left) as ready:
        if not ready:
            return
        try:
            for options_prefix, ksp_type, pc_type in SOLVERS:
                ksp = PETSc.KSP().create(comm=PETSc.COMM_SELF)
                made.append(ksp)
                ksp.setOptionsPrefix(options_prefix)
                ksp.setType(ksp_type)
                ksp.getPC().setType(pc_type)
                ksp.setFromOptions()
            tao = PETSc.TAO().create(comm=PETSc.COMM_SELF)
            made.append(tao)
            tao.setType(PETSc.TAO.Type.BLMVM)
            tao.setFromOptions()
            part = PETSc.MatPartitioning().create(comm=PETSc.COMM_SELF)
            made.append(part)
            part.setOptionsPrefix("part_")
            part.setFromOptions()
            snes = PETSc.SNES().create(comm=PETSc.COMM_SELF)
            made.append(snes)
            snes.setOptionsPrefix("hyper_")
            snes.setType(PETSc.SNES.Type.NEWTONLS)
            snes.setFromOptions()
        except PETSc.Error as exc:
            if exc.ierr in PETSC_INPUT_ERRORS:
                raise InputError(refused(exc, left), collective=True) from None
            # anything else is for the run's own objects to meet, or not
        finally:
            for obj in made:
                obj.destroy()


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
    from .startup import unused_petsc_options

    for name in unused_petsc_options():
        print0(comm, f"{prefix.rstrip('_')}: WARNING: option {printable(name, None)} was not used by this run (misspelt, or for "
                     f"an object this run does not make)", file=sys.stderr)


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
