"""Test set-up shared by the serial run and the `mpirun -n 2` run of the tests marked mpi."""
import gc
import os
import subprocess
import sys

import petsc4py

petsc4py.init([sys.argv[0]])

import pytest  # noqa: E402
from petsc4py import PETSc  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "tests"))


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


def run_taoreg(args, ranks=1, cwd=None, timeout=600):
    """Run the command line as a user would; returns the CompletedProcess."""
    cmd = [sys.executable, "-m", "taoreg", *args]
    if ranks > 1:
        cmd = ["mpirun", "--oversubscribe", "-n", str(ranks), *cmd]
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
    env["PYTHONPATH"] = ROOT + os.pathsep + env.get("PYTHONPATH", "")
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)


@pytest.fixture
def taoreg_cli():
    return run_taoreg
