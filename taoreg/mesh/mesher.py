"""The meshers, CGAL (through pygalmesh) and gmsh, run in a child process of their own.

Why a child process:

- interruptible: CGAL and gmsh work for seconds to minutes in C++ without coming back to
  Python, which would hold SIGINT (Ctrl-C, a scheduler's signal) until they return.  The
  parent waits on a pipe, which SIGINT interrupts; it then kills the child and the run ends
  with "taoreg: interrupted".  The child ignores SIGINT, and dies with its parent
  (PR_SET_PDEATHSIG), so a killed run leaves no mesher behind.
- contained: gmsh's FLTK writes its preferences when gmsh starts, to ~/.fltk and, for root,
  /etc/fltk.  The child's HOME and TMPDIR are in a private temporary folder, and a child of
  root runs as the unprivileged user nobody (uid and gid 65534) once its libraries are loaded,
  so it can write nowhere but there; the folder is removed when the mesher closes.  (Where root
  cannot become nobody, in a user namespace that does not map uid 65534 as some containers
  have, the child stays root, and gmsh may write /etc/fltk.)
- bounded: the child's address space is limited to what it has when it starts plus the memory
  available on the machine (MemAvailable), so a mesh too large for the machine ends as one
  error instead of swapping the machine to a halt.

Requests and replies are pickles over a socket of their own: (task, args, kwargs) -> ("ok",
result) or ("error", kind, message), kind "input" for an InputError raised by the task; the
parent unpickles nothing but tuples, strings, numbers and NumPy arrays.  A child that died
(killed, crashed) is replaced at the next request.
The tasks are module-level functions named in TASKS, so that the same code runs in-process in
the tests.  Rank 0 only: meshing happens there.
"""
import os
import pickle
import select
import shutil
import signal
import socket
import subprocess
import sys
import tempfile

from ..errors import InputError

# task name -> (module, function) that the child runs
TASKS = {
    "cgal": ("taoreg.mesh.cgal", "run_cgal"),
    "fill": ("taoreg.mesh.grading", "fill"),
}
# seconds between two looks at the child's reply (and at a pending SIGINT)
WAKE = 0.1
# the user and group a child of root runs as: nobody, whatever /etc/passwd says
NOBODY = 65534


class MesherError(RuntimeError):
    """The mesher failed (not on bad input): its last word, or how the child ended."""


class Mesher:
    """One child process that runs TASKS on request: mesher(task, *args, **kwargs) returns what
    the task returns, or raises the task's InputError, or MesherError.  A context manager:
    closing it ends the child and removes its folder.  KeyboardInterrupt while waiting kills
    the child and propagates."""

    def __init__(self):
        self.folder = tempfile.mkdtemp(prefix="taoreg-mesher-")
        self.home, self.tmp = os.path.join(self.folder, "home"), os.path.join(self.folder, "tmp")
        os.mkdir(self.home, 0o700)
        os.mkdir(self.tmp, 0o700)
        self.root = os.geteuid() == 0
        if self.root:  # nobody may reach and write its TMPDIR, not its HOME (FLTK's preferences go nowhere)
            try:
                os.chown(self.tmp, NOBODY, NOBODY)
                os.chmod(self.folder, 0o711)
            except OSError:  # no nobody here (a user namespace that does not map it): the child stays root
                self.root = False
        self.proc = None
        self._start()

    def _start(self):
        """A new child; its replies come on a socket of their own (not its stdout, which a
        library's print would garble)."""
        env = dict(os.environ, HOME=self.home, TMPDIR=self.tmp, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
        env = {k: v for k, v in env.items() if not k.startswith(("OMPI_", "PMIX_"))}  # not a rank of the job
        env["PYTHONPATH"] = os.pathsep.join(os.path.abspath(p) for p in sys.path)  # the parent's taoreg
        # a socket, not a pipe: writing to a pipe whose reader died raises SIGPIPE, which
        # PETSc's signal handler turns into a crash; a socket's send takes MSG_NOSIGNAL
        self.sock, theirs = socket.socketpair()
        try:
            self.proc = subprocess.Popen([sys.executable, "-m", "taoreg.mesh.mesher", "1" if self.root else "0",
                                          str(theirs.fileno())], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                         stderr=subprocess.DEVNULL, pass_fds=(theirs.fileno(),), env=env,
                                         cwd=self.tmp)
        finally:
            theirs.close()
        self.replies = self.sock.makefile("rb")

    def __call__(self, task, *args, **kwargs):
        if self.proc.poll() is not None:  # killed or crashed on an earlier task: a fresh one
            self._disconnect()
            self._start()
        try:
            self.sock.sendall(pickle.dumps((task, args, kwargs), protocol=pickle.HIGHEST_PROTOCOL),
                              socket.MSG_NOSIGNAL)
            # a signal may be delivered to any thread of the process (OpenBLAS has some), and
            # then does not interrupt a read blocked in this one: wait in short polls, so that
            # Python's SIGINT handler runs here within WAKE seconds
            while not select.select([self.sock], [], [], WAKE)[0]:
                pass
            reply = _Replies(self.replies).load()
        except KeyboardInterrupt:
            self.close()
            raise
        except (EOFError, OSError, pickle.UnpicklingError):
            raise MesherError(self._ended()) from None
        if reply[0] == "ok":
            return reply[1]
        if reply[1] == "input":
            raise InputError(reply[2])
        raise MesherError(reply[2])

    def _ended(self):
        """How the child ended, for a message."""
        try:
            status = self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            status = self.proc.wait()
        if status < 0 and -status == signal.SIGKILL:
            return "the mesher was killed (out of memory?)"
        if status < 0:
            return f"the mesher crashed ({signal.Signals(-status).name})"
        return f"the mesher ended with status {status}"

    def _disconnect(self):
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()
        self.replies.close()
        self.sock.close()

    def close(self):
        self._disconnect()
        shutil.rmtree(self.folder, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


class _Replies(pickle.Unpickler):
    """The child's replies, unpickled with nothing but what they hold (tuples, strings, numbers
    and NumPy arrays): a child that runs as nobody must not make its root parent run code."""

    ALLOWED = {("numpy.core.multiarray", "_reconstruct"), ("numpy", "ndarray"), ("numpy", "dtype"),
               ("numpy.core.multiarray", "scalar"), ("numpy.core.numeric", "_frombuffer"),
               ("numpy._core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "scalar"),
               ("numpy._core.numeric", "_frombuffer"), ("builtins", "float"), ("builtins", "int")}

    def find_class(self, module, name):
        if (module, name) in self.ALLOWED:
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"the mesher replied with {module}.{name}")


def task(name):
    """The function of a task (in-process: what the child calls)."""
    import importlib

    module, function = TASKS[name]
    return getattr(importlib.import_module(module), function)


def available_memory():
    """The memory available on the machine (bytes, MemAvailable), or None where unknown."""
    try:
        with open("/proc/meminfo") as fh:
            return next(int(l.split()[1]) * 1024 for l in fh if l.startswith("MemAvailable:"))
    except (OSError, ValueError, StopIteration):
        return None


def _address_space():
    with open("/proc/self/status") as fh:
        return next(int(l.split()[1]) * 1024 for l in fh if l.startswith("VmSize:"))


def _confine(drop):
    """The child, before its first task: its libraries loaded, then (drop) root's privileges
    given up, death with the parent, the memory bound."""
    import ctypes
    import resource

    for name in TASKS:  # everything the tasks import, while files may still be read
        task(name)
    import gmsh  # noqa: F401 - libgmsh (and FLTK) loaded now
    import meshio  # noqa: F401 - pygalmesh reads CGAL's output with it
    import pygalmesh  # noqa: F401

    if drop:
        try:
            os.setgroups([])
            os.setgid(NOBODY)
            os.setuid(NOBODY)
        except OSError:  # a user namespace without nobody (some containers): meshing still works
            drop = False
    libc = ctypes.CDLL(None, use_errno=True)
    libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG, after the change of user, which clears it
    if drop:
        libc.prctl(4, 0)  # PR_SET_DUMPABLE 0: no other process of nobody's may trace it
    if os.getppid() == 1:
        sys.exit(0)  # the parent is gone already
    free = available_memory()
    if free is not None:
        limit = _address_space() + free
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))


def _serve():
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles it, and kills the child
    drop, fd = sys.argv[1] == "1", int(sys.argv[2])
    _confine(drop)
    channel = socket.socket(fileno=fd)
    stdin, stdout = channel.makefile("rb"), channel.makefile("wb")
    while True:
        try:
            name, args, kwargs = pickle.load(stdin)
        except EOFError:
            return
        try:
            reply = ("ok", task(name)(*args, **kwargs))
        except InputError as exc:
            reply = ("error", "input", exc.marked)
        except MemoryError:
            reply = ("error", "memory", "the mesher ran out of memory")
        except Exception as exc:  # noqa: BLE001 - the parent gets the message
            reply = ("error", type(exc).__name__, str(exc).strip().splitlines()[0] if str(exc).strip()
                     else type(exc).__name__)
        pickle.dump(reply, stdout, protocol=pickle.HIGHEST_PROTOCOL)
        stdout.flush()


if __name__ == "__main__":
    _serve()
