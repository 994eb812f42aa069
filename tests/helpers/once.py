"""Inputs that several test files share, made once per pytest session however many workers
(pytest-xdist) run the files: the first worker to ask makes them, the others wait for it."""
import fcntl
import os


def made_once(tmp_path_factory, name, make):
    """The folder `name`, filled by make(folder) once per session; a make that failed is tried
    again by the next caller.  Not for tests that run on several MPI ranks at once."""
    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent  # the session's folder, shared by its workers
    folder = root / f"shared-{name}"
    with open(root / f"shared-{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
        if not (folder / ".made").exists():
            folder.mkdir(exist_ok=True)
            make(folder)
            (folder / ".made").touch()
    return folder
