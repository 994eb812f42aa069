"""Test set-up shared by the serial run and the `mpirun -n 2` run of the tests marked mpi."""
import gc
import sys

import petsc4py

petsc4py.init([sys.argv[0]])

import pytest  # noqa: E402
from petsc4py import PETSc  # noqa: E402

from tests.helpers.cli import run_taoreg  # noqa: E402


@pytest.fixture(autouse=True)
def _collective_cleanup():
    """dolfinx-style: a barrier and garbage collection around each test, so that PETSc
    objects are destroyed in the same order on every rank."""
    yield
    gc.collect()
    PETSc.COMM_WORLD.barrier()


@pytest.fixture
def petsc_options():
    """Set PETSc options for one test; they are removed afterwards."""
    db = PETSc.Options()
    given = []

    def set_(**kv):
        for k, v in kv.items():
            db.setValue(k, v)
            given.append(k)

    yield set_
    for k in given:
        db.delValue(k)


@pytest.fixture
def comm():
    return PETSc.COMM_WORLD.tompi4py()


@pytest.fixture
def taoreg_cli():
    return run_taoreg
