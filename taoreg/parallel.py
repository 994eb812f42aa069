"""MPI helpers: rank-0 work whose errors reach every rank, printing from rank 0, and each
process's peak memory."""
import resource

from petsc4py import PETSc

from .errors import InputError, TaoregError, everywhere


def world():
    """The mpi4py communicator behind PETSc.COMM_WORLD."""
    return PETSc.COMM_WORLD.tompi4py()


def on_root(comm, fn, *args, **kwargs):
    """Run fn on rank 0 only; an error there is raised on every rank (so none waits forever).
    An OSError (a full disk, a file size limit, a permission) is the machine's answer to an
    input or an output, not a bug: it becomes an InputError of one line naming the file.

    Returns fn's result on rank 0 and None elsewhere.
    """
    result, error = None, None
    if comm.rank == 0:
        try:
            result = fn(*args, **kwargs)
        except TaoregError as exc:
            error = exc
        except OSError as exc:
            error = InputError(f"{exc.strerror or exc}{f': {exc.filename}' if exc.filename else ''}")
    error = comm.bcast(error, root=0)
    if error is not None:
        raise everywhere(error)
    return result


def bcast_on_root(comm, fn, *args, **kwargs):
    """Like on_root, and the result is broadcast to every rank."""
    return comm.bcast(on_root(comm, fn, *args, **kwargs), root=0)


def print0(comm, *args, **kwargs):
    """Print from rank 0 only, flushed so progress lines appear as they happen."""
    if comm.rank == 0:
        print(*args, **kwargs, flush=True)


def peak_rss_mb():
    """This process's peak resident memory so far (MB); local, not collective (sum it over ranks)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
