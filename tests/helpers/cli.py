"""The command line as a user runs it, in a child process (also under mpirun)."""
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
MPI_AS_ROOT = {"OMPI_ALLOW_RUN_AS_ROOT": "1", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM": "1"}
# OpenMPI settings a child keeps; the rest of OMPI_* and PMIX_* is the MPI job of this process
# (a pytest worker started by a process that had initialized MPI inherits it), which would
# make a child's mpirun take itself for a nested launch and fail
KEEP = ("OMPI_ALLOW_RUN_AS_ROOT", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "OMPI_MCA_btl_vader_single_copy_mechanism")


def env(**extra):
    """The environment of a child process: the checkout first on the path, mpirun allowed as
    root, no MPI job of this process."""
    e = {k: v for k, v in os.environ.items() if k in KEEP or not k.startswith(("OMPI_", "PMIX_"))}
    e.update(MPI_AS_ROOT)
    e["PYTHONPATH"] = ROOT + os.pathsep + e.get("PYTHONPATH", "")
    e.update(extra)
    return e


def run_taoreg(args, ranks=1, cwd=None, timeout=600, module="taoreg"):
    """Run `python -m module args` as a user would; returns the CompletedProcess."""
    cmd = [sys.executable, "-m", module, *args]
    if ranks > 1:
        cmd = ["mpirun", "--oversubscribe", "-n", str(ranks), *cmd]
    return subprocess.run(cmd, cwd=cwd, env=env(), capture_output=True, text=True, timeout=timeout)
