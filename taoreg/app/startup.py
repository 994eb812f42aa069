"""Start-up shared by the entry points (taoreg, taoreg.phantom, taoreg.compare).

petsc4py.init() comes before anything imports PETSc.  -help is held back from PETSc so that
the application's own option table can be printed before PETSc's.  Options files are
checked first: PETSc aborts with a page of diagnostics on a bad one (and crashes on one
that includes itself), where a user should get one line naming the file.
"""
import os
import sys

HELP_FLAGS = ("-help", "--help", "-h")
VERSION_FLAGS = ("-version", "--version")
MAX_DEPTH = 10


class StartupError(Exception):
    pass


def check_options_file(path, depth=0, seen=()):
    """Refuse an options file PETSc could not read: missing, not text, not '-option value'
    lines, or including itself."""
    if depth > MAX_DEPTH or os.path.abspath(path) in seen:
        raise StartupError(f"options file {path} includes itself (through -options_file)")
    if not os.path.isfile(path):
        raise StartupError(f"options file {path} does not exist")
    try:
        with open(path, "rb") as fh:
            text = fh.read().decode("utf-8")
    except UnicodeDecodeError:
        raise StartupError(f"options file {path} is not text (it has bytes that are not UTF-8)") from None
    except OSError as exc:
        raise StartupError(f"cannot read options file {path}: {exc.strerror}") from None
    for number, line in enumerate(text.splitlines(), start=1):
        words = line.split()
        if not words or words[0][0] in "#!" or words[0] == "alias":
            continue
        if not words[0].startswith("-") or any(not c.isprintable() for c in line):
            raise StartupError(f"options file {path}, line {number}: expected '-option value', "
                               f"found {words[0][:40]!r}")
        if words[0] == "-options_file":
            if len(words) < 2:
                raise StartupError(f"options file {path}, line {number}: -options_file needs a file name")
            nested = words[1]
            if not os.path.isabs(nested) and not os.path.exists(nested):
                nested = os.path.join(os.path.dirname(path), nested)
            check_options_file(words[1] if os.path.exists(words[1]) else nested, depth + 1,
                               seen + (os.path.abspath(path),))


def shipped_dirs():
    """Where the options files shipped with taoreg are (each holding options/): share/taoreg
    under the data path of the installation's scheme (setup.cfg's data_files: the prefix, a
    --user base, Debian's /usr/local), and the checkout the package runs from."""
    import sysconfig

    here = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    bases = [sys.prefix, sysconfig.get_path("data")]
    try:
        from importlib import metadata

        bases.append(str(metadata.distribution("taoreg").locate_file("")))
    except Exception:  # noqa: BLE001 - not installed (a checkout on the path)
        pass
    bases.append(os.path.join(os.path.expanduser("~"), ".local"))
    folders = [os.path.join(b, "share", "taoreg") for b in dict.fromkeys(bases)]
    return folders + [here]


def resolve_options_file(path):
    """path itself when it exists; else, for a relative name of a shipped options file
    (options/demo.opts, demo.opts), the file shipped with taoreg, said on the console (so the
    README's commands work from anywhere); else path (check_options_file then says it does
    not exist)."""
    if os.path.exists(path) or os.path.isabs(path) or not path.endswith(".opts"):
        return path
    name = path[len("options/"):] if path.startswith("options/") else path
    if os.sep in name or "/" in name:
        return path
    for folder in shipped_dirs():
        candidate = os.path.join(folder, "options", name)
        if os.path.isfile(candidate):
            print(f"taoreg: {path} is not here: using the shipped {candidate}", file=sys.stderr, flush=True)
            return candidate
    return path


def check_arguments(argv):
    """Refuse a command line PETSc would misread; returns it with each -options_file
    resolved (resolve_options_file)."""
    argv = list(argv)
    if len(argv) > 1 and not argv[1].startswith("-"):
        # "taoreg run.opts": every argument is an option (PETSc's database would ignore it);
        # shown escaped (taoreg.app.options.printable would import PETSc before its start)
        shown = argv[1].encode("unicode_escape").decode("ascii")[:60]
        raise StartupError(f"unexpected argument '{shown}': arguments are options (-name value); "
                           f"an options file is given as -options_file FILE")
    for i, a in enumerate(argv[1:], start=1):
        try:
            a.encode("utf-8")
        except UnicodeEncodeError:
            raise StartupError(f"argument {i} of the command line is not valid UTF-8 text") from None
        if a == "-options_file":
            if i + 1 >= len(argv):
                raise StartupError("-options_file needs a file name")
            argv[i + 1] = resolve_options_file(argv[i + 1])
            check_options_file(argv[i + 1])
    return argv


def version_text(program="taoreg"):
    """'taoreg 0.1.0 (petsc4py 3.18.5, Python 3.11.2)': the versions, without starting PETSc."""
    import platform
    from importlib import metadata

    def version(dist):
        try:
            return metadata.version(dist)
        except metadata.PackageNotFoundError:
            return "unknown"

    return f"{program} {version('taoreg')} (petsc4py {version('petsc4py')}, Python {platform.python_version()})"


def init_petsc(argv=None, program="taoreg"):
    """Initialize PETSc from the command line; returns True when -help was asked for."""
    import petsc4py

    argv = list(sys.argv if argv is None else argv)
    if any(a in VERSION_FLAGS for a in argv[1:]):
        print(version_text(program), flush=True)
        sys.exit(0)
    try:
        argv = check_arguments(argv)
    except StartupError as exc:
        print(f"{program}: error: {exc}", file=sys.stderr, flush=True)
        sys.exit(2)
    kept = [a for a in argv if a not in HELP_FLAGS]
    petsc4py.init(kept)
    return len(kept) != len(argv)


def tool_main(program, run, options):
    """The entry point of a tool with its own options (taoreg.phantom, taoreg.compare): PETSc
    started from the command line, then run(comm, opts) over the table options() under the
    prefix -PROGRAM_; returns the exit status."""
    want_help = init_petsc(sys.argv, program=program)
    from .run import run_app  # imports PETSc: only now

    return run_app(run, options(), f"{program}_", want_help=want_help)


# Options PETSc itself reads only at PetscFinalize or at start-up, which no object of a run
# uses: never reported as unused.
READ_BY_PETSC = ("log_", "options_", "malloc", "memory_", "objects_", "on_error", "fp_trap", "info",
                 "help", "version", "saws", "viewer", "display", "nox", "no_signal_handler", "debugger",
                 "start_in_debugger", "stop_for_debugger", "checkstack", "mpi_", "use_gpu", "device_")


def unused_petsc_options():
    """The options in PETSc's database that nothing has read so far, as '-name' strings
    (this rank).  PetscOptionsLeftGet is not in petsc4py 3.18, so it is called through ctypes
    on the libpetsc the process has loaded; where that fails, nothing is reported."""
    import ctypes
    import re

    import numpy as np
    from petsc4py import PETSc

    try:
        with open("/proc/self/maps") as fh:
            lib = sorted(set(re.findall(r"(/\S*libpetsc\S*\.so\S*)", fh.read())))[0]
        petsc = ctypes.CDLL(lib)
        int_t = ctypes.c_int64 if np.dtype(PETSc.IntType).itemsize == 8 else ctypes.c_int
        n, names, values = int_t(), ctypes.POINTER(ctypes.c_char_p)(), ctypes.POINTER(ctypes.c_char_p)()
        args = [ctypes.c_void_p, ctypes.POINTER(int_t), ctypes.POINTER(ctypes.POINTER(ctypes.c_char_p)),
                ctypes.POINTER(ctypes.POINTER(ctypes.c_char_p))]
        petsc.PetscOptionsLeftGet.argtypes = petsc.PetscOptionsLeftRestore.argtypes = args
        if petsc.PetscOptionsLeftGet(None, ctypes.byref(n), ctypes.byref(names), ctypes.byref(values)):
            return []
        left = [names[i].decode() for i in range(n.value)]
        petsc.PetscOptionsLeftRestore(None, ctypes.byref(n), ctypes.byref(names), ctypes.byref(values))
    except (OSError, IndexError, AttributeError):
        return []
    return ["-" + name for name in left if not name.startswith(READ_BY_PETSC)]
