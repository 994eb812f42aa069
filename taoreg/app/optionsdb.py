"""PETSc's options database once PETSc has started: the options nothing has read (reached
through ctypes, for what petsc4py 3.18 lacks), a scratch copy of the database, and the
check of the values of PETSc's options.

The values of PETSc's options are checked before any work (check_petsc_options): the PETSc
objects a run makes are made once with the options given, on a scratch copy of the options
database, and a value PETSc refuses there (-elast_ksp_rtol abc) ends the run at once, also
when the run itself would never have read it (a direct solve reads no -elast_ksp_rtol).
Every rank has the same options: the check is collective; what nothing read is this rank's.
Imports PETSc: imported once PETSc is initialized (taoreg.app.startup.init_petsc).
"""
import contextlib
import ctypes
import re

import numpy as np
from petsc4py import PETSc

from ..errors import InputError
from .options import printable

# PETSc's error codes for a bad option: no support (56), wrong argument (62), out of range
# (63), not one of the choices (83), unknown type (86), no such factorization package (92).
PETSC_INPUT_ERRORS = (56, 62, 63, 83, 86, 92)
# The objects a run makes, as (prefix, KSP type, PC type) for the solvers: the elasticity
# solver and the solver of prescribed displacements, iterative or direct (fem.solver).
SOLVERS = [(prefix, ksp, pc) for prefix in ("elast_", "prescribed_")
           for ksp, pc in (("cg", "gamg"), ("preonly", "cholesky"))]
# Options PETSc itself reads only at PetscFinalize or at start-up, which no object of a run
# uses: never reported as unused.
READ_BY_PETSC = ("log_", "options_", "malloc", "memory_", "objects_", "on_error", "fp_trap", "info",
                 "help", "version", "saws", "viewer", "display", "nox", "no_signal_handler", "debugger",
                 "start_in_debugger", "stop_for_debugger", "checkstack", "mpi_", "use_gpu", "device_")


def petsc_library():
    """The libpetsc this process has loaded, through ctypes (for what petsc4py 3.18 lacks), and
    the C type of PetscInt; None where that fails."""
    try:
        with open("/proc/self/maps") as fh:
            lib = sorted(set(re.findall(r"(/\S*libpetsc\S*\.so\S*)", fh.read())))[0]
        petsc = ctypes.CDLL(lib)
    except (OSError, IndexError):
        return None
    return petsc, ctypes.c_int64 if np.dtype(PETSc.IntType).itemsize == 8 else ctypes.c_int


def options_left():
    """[(name, value)] of the options in PETSc's database that nothing has read so far (this
    rank; value None for a flag), their values as given (petsc4py's getAll splits a value at
    its spaces, and reading a value marks it used); None where ctypes cannot reach PETSc."""
    found = petsc_library()
    if found is None:
        return None
    petsc, int_t = found
    try:
        n, names, values = int_t(), ctypes.POINTER(ctypes.c_char_p)(), ctypes.POINTER(ctypes.c_char_p)()
        args = [ctypes.c_void_p, ctypes.POINTER(int_t), ctypes.POINTER(ctypes.POINTER(ctypes.c_char_p)),
                ctypes.POINTER(ctypes.POINTER(ctypes.c_char_p))]
        petsc.PetscOptionsLeftGet.argtypes = petsc.PetscOptionsLeftRestore.argtypes = args
        if petsc.PetscOptionsLeftGet(None, ctypes.byref(n), ctypes.byref(names), ctypes.byref(values)):
            return None
        left = [(names[i].decode(errors="replace"), None if values[i] is None else values[i].decode(errors="replace"))
                for i in range(n.value)]
        petsc.PetscOptionsLeftRestore(None, ctypes.byref(n), ctypes.byref(names), ctypes.byref(values))
    except AttributeError:
        return None
    return left


@contextlib.contextmanager
def scratch_options(pairs):
    """Inside: a new PETSc options database holding pairs [(name, value)] is the default one
    (PetscOptionsPush), so that objects made there read it while the run's database keeps
    its record of what was read (options_left).  Yields False (and changes nothing) where
    ctypes cannot reach PETSc."""
    found = petsc_library()
    db = ctypes.c_void_p()
    try:
        petsc = found[0]
        petsc.PetscOptionsCreate.argtypes = petsc.PetscOptionsDestroy.argtypes = [ctypes.POINTER(ctypes.c_void_p)]
        petsc.PetscOptionsSetValue.argtypes = [ctypes.c_void_p, ctypes.c_char_p, ctypes.c_char_p]
        petsc.PetscOptionsPush.argtypes = [ctypes.c_void_p]
        petsc.PetscOptionsPop.argtypes = []
        made = not petsc.PetscOptionsCreate(ctypes.byref(db))
    except (TypeError, AttributeError):
        made = False
    if not made:
        yield False
        return
    try:
        for name, value in pairs:
            petsc.PetscOptionsSetValue(db, ("-" + name).encode(), None if value is None else value.encode())
        pushed = not petsc.PetscOptionsPush(db)
        try:
            yield pushed
        finally:
            if pushed:
                petsc.PetscOptionsPop()
    finally:
        petsc.PetscOptionsDestroy(ctypes.byref(db))


def unused_petsc_options():
    """The options in PETSc's database that nothing has read so far, as '-name' strings
    (this rank); where ctypes cannot reach PETSc, nothing is reported."""
    return ["-" + name for name, _ in options_left() or () if not name.startswith(READ_BY_PETSC)]


def petsc_reason(exc):
    """PETSc's last line of explanation in a petsc4py error ('error code 86' and then its
    call stack, one '[rank] function() at file:line' per frame, and the messages)."""
    lines = [l.split("]", 1)[-1].strip() for l in str(exc).splitlines()[1:]]
    said = [l for l in lines if l and "() at " not in l]
    return said[-1] if said else str(exc).splitlines()[0]


def blame(reason, options):
    """' (-elast_ksp_rtol abc)': the options [(name, value)] whose value PETSc's reason quotes."""
    named = [f"-{name} {value}" for name, value in options
             if value and re.search(rf"(?<![\w.-]){re.escape(value)}(?![\w.-])", reason)]
    return f" ({', '.join(named)})" if 0 < len(named) <= 3 else ""


def refused(exc, options):
    """The message of a PETSc error over the options given: its reason, and the option."""
    reason = petsc_reason(exc)
    return f"PETSc refused an option: {printable(reason, None)}{printable(blame(reason, options), None)}"


def check_petsc_options(prefix):
    """Refuse, before any work, a value PETSc refuses in an option of an object the run makes
    (KSP, PC, TAO, SNES, MatPartitioning: see the module's docstring), with PETSc's reason and
    the option on one line (collective: every rank has the same options).  Options under the
    application's prefix are its own (AppOptions); an object's options read only at its
    set-up (the levels of GAMG, MUMPS's) are checked when the run reads them."""
    # (-help in an options file would make the scratch objects print their help too)
    left = [(n, v) for n, v in options_left() or () if not n.lower().startswith(prefix.lower()) and n != "help"]
    if not left:
        return
    made = []
    with scratch_options(left) as ready:
        if not ready:
            return
        try:
            for options_prefix, ksp_type, pc_type in SOLVERS:
                ksp = PETSc.KSP().create(comm=PETSc.COMM_SELF)
                made.append(ksp)
                ksp.setOptionsPrefix(options_prefix)
                ksp.setType(ksp_type)
                ksp.getPC().setType(pc_type)
                ksp.setFromOptions()
            tao = PETSc.TAO().create(comm=PETSc.COMM_SELF)
            made.append(tao)
            tao.setType(PETSc.TAO.Type.BLMVM)
            tao.setFromOptions()
            part = PETSc.MatPartitioning().create(comm=PETSc.COMM_SELF)
            made.append(part)
            part.setOptionsPrefix("part_")
            part.setFromOptions()
            snes = PETSc.SNES().create(comm=PETSc.COMM_SELF)
            made.append(snes)
            snes.setOptionsPrefix("hyper_")
            snes.setType(PETSc.SNES.Type.NEWTONLS)
            snes.setFromOptions()
        except PETSc.Error as exc:
            if exc.ierr in PETSC_INPUT_ERRORS:
                raise InputError(refused(exc, left), collective=True) from None
            # anything else is for the run's own objects to meet, or not
        finally:
            for obj in made:
                obj.destroy()
