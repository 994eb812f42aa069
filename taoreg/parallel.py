"""MPI helpers: rank-0 work whose errors reach every rank, printing from rank 0, and each
process's peak memory."""
import resource
import time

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
    result, error = attempt(fn, *args, **kwargs) if comm.rank == 0 else (None, None)
    error = comm.bcast(error, root=0)
    if error is not None:
        raise everywhere(error)
    return result


def shared(comm, fn, items, cost=None):
    """[fn(item) for item in items], the items dealt over the ranks (the costliest first, each
    to the rank with the least cost so far; cost(item): a number, default 1) and every result
    on every rank; an error on any rank is raised on every rank, as on_root does.  Collective;
    items: the same sequence on every rank."""
    items = list(items)
    costs = [1.0 if cost is None else float(cost(item)) for item in items]
    load, owner = [0.0] * comm.size, [0] * len(items)
    for k in sorted(range(len(items)), key=lambda k: -costs[k]):
        owner[k] = min(range(comm.size), key=lambda r: load[r])
        load[owner[k]] += costs[k]
    mine, error = attempt(lambda: {k: fn(items[k]) for k in range(len(items)) if owner[k] == comm.rank})
    parts = comm.allgather((mine or {}, error))
    for _, err in parts:
        if err is not None:
            raise everywhere(err)
    results = {k: v for part, _ in parts for k, v in part.items()}
    return [results[k] for k in range(len(items))]


def attempt(fn, *args, **kwargs):
    """(fn's result, None), or (None, the error) for a TaoregError or an OSError (as an
    InputError of one line naming the file): what on_root and shared pass to every rank.  Local."""
    try:
        return fn(*args, **kwargs), None
    except TaoregError as exc:
        return None, exc
    except OSError as exc:
        return None, InputError(f"{exc.strerror or exc}{f': {exc.filename}' if exc.filename else ''}")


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


def stage_end(timing, stage, started):
    """Record a stage's end in the dict `timing`: its seconds since `started` (perf_counter) as
    timing[stage + "_s"], and this process's peak resident memory so far (MB) as
    timing["peak_rss_mb"][stage] (the peak only grows: the stage that raised it is the first
    whose value it is).  Local."""
    timing[stage + "_s"] = time.perf_counter() - started
    timing.setdefault("peak_rss_mb", {})[stage] = peak_rss_mb()
