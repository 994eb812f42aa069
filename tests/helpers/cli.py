"""The command line as a user runs it, in a child process (also under mpirun)."""
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
MPI_AS_ROOT = {"OMPI_ALLOW_RUN_AS_ROOT": "1", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM": "1"}


def env(**extra):
    """The environment of a child process: the checkout first on the path, mpirun allowed as root."""
    e = dict(os.environ, **MPI_AS_ROOT)
    e["PYTHONPATH"] = ROOT + os.pathsep + e.get("PYTHONPATH", "")
    e.update(extra)
    return e


def run_taoreg(args, ranks=1, cwd=None, timeout=600, module="taoreg"):
    """Run `python -m module args` as a user would; returns the CompletedProcess."""
    cmd = [sys.executable, "-m", module, *args]
    if ranks > 1:
        cmd = ["mpirun", "--oversubscribe", "-n", str(ranks), *cmd]
    return subprocess.run(cmd, cwd=cwd, env=env(), capture_output=True, text=True, timeout=timeout)
