"""Start-up shared by the entry points (taoreg, taoreg.phantom, taoreg.compare).

petsc4py.init() comes before anything imports PETSc.  -help is held back from PETSc so that
the application prints its own option table (and PETSc's options with `-help petsc`).
-version is answered without starting PETSc.  Before PETSc starts, the command line and
every source of options it comes with are read as PETSc would read them
(taoreg.app.sources), and what PETSc would refuse or misread is said in one line; an options
file of the README's (options/demo.opts) is found among the files shipped with taoreg when
it is not in the current folder.
"""
import os
import sys

from .sources import read_options
from .syntax import StartupError, valid_key

HELP_FLAGS = ("-help", "--help", "-h")
VERSION_FLAGS = ("-version", "--version")
# What the start read, for the run's provenance (taoreg.app.provenance): {lower-case name:
# (name, value, where)} of every option of every source (where "": the command line)
STARTED = {"options": None}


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


def check_arguments(argv, environ=None):
    """Refuse a command line (and the options files, petscrc files and PETSC_OPTIONS it comes
    with) that PETSc would refuse or misread (read_options); returns it with each
    -options_file resolved (resolve_options_file)."""
    argv = list(argv)
    for i, a in enumerate(argv[1:], start=1):
        try:
            a.encode("utf-8")
        except UnicodeEncodeError:
            raise StartupError(f"argument {i} of the command line is not valid UTF-8 text") from None
    for i in range(1, len(argv) - 1):
        if argv[i].lower() == "-options_file" and argv[i + 1][:1] != "-":
            argv[i + 1] = resolve_options_file(argv[i + 1])
    STARTED["options"] = dict(read_options(argv, environ).names)
    return argv


def without_help(argv):
    """(argv without -help and the value PETSc would give it; False without -help, "petsc"
    for `-help petsc` (PETSc's options are asked for), True for -help with any other or no
    value)."""
    kept, i, want = [], 0, False
    while i < len(argv):
        if i and argv[i] in HELP_FLAGS:
            value = argv[i + 1] if i + 1 < len(argv) and argv[i + 1] and not valid_key(argv[i + 1]) else None
            want = "petsc" if (value or "").lower() == "petsc" or want == "petsc" else True
            i += 2 if value is not None else 1
            continue
        kept.append(argv[i])
        i += 1
    return kept, want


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
    """Initialize PETSc from the command line; returns what -help asked for (without_help)."""
    import petsc4py

    argv = list(sys.argv if argv is None else argv)
    if any(a in VERSION_FLAGS for a in argv[1:]):
        print(version_text(program), flush=True)
        sys.exit(0)
    argv, want_help = without_help(argv)
    try:
        argv = check_arguments(argv)
    except StartupError as exc:
        print(f"{program}: error: {exc}", file=sys.stderr, flush=True)
        sys.exit(2)
    petsc4py.init(argv)
    return want_help


def tool_main(program, run, options):
    """The entry point of a tool with its own options (taoreg.phantom, taoreg.compare): PETSc
    started from the command line, then run(comm, opts) over the table options() under the
    prefix -PROGRAM_; returns the exit status."""
    want_help = init_petsc(sys.argv, program=program)
    from .run import run_app  # imports PETSc: only now

    return run_app(run, options(), f"{program}_", want_help=want_help)
