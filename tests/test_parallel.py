"""Rank-0 work (taoreg.parallel.on_root): its errors reach every rank as one line."""
import errno

import pytest

from taoreg.errors import InputError
from taoreg.parallel import on_root, world


@pytest.mark.mpi
def test_an_os_error_on_rank_0_is_one_input_error_on_every_rank():
    """A full disk met by rank 0 alone (a lock written, a stale file removed) was a traceback
    and MPI_Abort; now every rank raises the same one-line error."""
    def full():
        raise OSError(errno.ENOSPC, "No space left on device", "/out/.taoreg.lock")

    with pytest.raises(InputError) as err:
        on_root(world(), full)
    assert str(err.value) == "No space left on device: /out/.taoreg.lock" and err.value.collective
    assert on_root(world(), lambda: 7) == (7 if world().rank == 0 else None)


def test_a_stage_end_records_its_seconds_and_the_peak_memory_so_far():
    # in a fresh interpreter: a test worker's own peak may be above what the test allocates
    import json
    import subprocess
    import sys

    code = """if True:
        import json, time
        from taoreg.parallel import peak_rss_mb, stage_end
        timing = {}
        t = time.perf_counter()
        stage_end(timing, "first", t)
        size = int(timing["peak_rss_mb"]["first"] + 200)  # MB: more than the peak so far, touched
        big = bytearray(size * 1024 * 1024)
        for i in range(0, len(big), 4096):
            big[i] = 1
        stage_end(timing, "second", t)
        print(json.dumps(dict(timing, now=peak_rss_mb())))
    """
    timing = json.loads(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                                       check=True).stdout)
    assert 0 <= timing["first_s"] <= timing["second_s"]
    first, second = timing["peak_rss_mb"]["first"], timing["peak_rss_mb"]["second"]
    assert second >= first + 150 and second <= timing["now"]


@pytest.mark.mpi
def test_shared_work_is_dealt_over_the_ranks_and_every_result_reaches_every_rank():
    from taoreg.parallel import shared

    comm = world()
    done = []

    def square(k):
        done.append(k)
        return k * k

    assert shared(comm, square, range(7), cost=lambda k: k) == [k * k for k in range(7)]
    counts = comm.allgather(len(done))
    assert sum(counts) == 7 and (comm.size == 1 or min(counts) >= 2)  # each item once, the work shared

    def fails_on_the_last(k):
        if k == 6:
            raise InputError("item 6 is bad")
        return k

    with pytest.raises(InputError, match="item 6 is bad"):
        shared(comm, fails_on_the_last, range(7))
