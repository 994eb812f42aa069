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
