"""checkpoint.h5: the state of a registration after each phase, and reading it back to resume.

The state (taoreg.inverse.state.RegistrationState) is independent of the partition, so a
run can resume on any number of ranks.  Rank 0 writes it under a fresh temporary name
(created exclusively, so that nothing planted there, a symlink say, is written through),
reads it back and checks its SHA-256 before renaming it into place: a killed run leaves the
previous checkpoint intact, and a write that the disk or a file size limit cut short (h5py
swallows the error at close) is refused rather than kept.  Saving is collective (every rank
calls the hook after each phase): an error writing it ends every rank with the same line
and exit status, not the one rank that writes.  The checksum is checked again on restart.
The file also records the run's settings, and a restart with other settings is refused,
naming them, unless -taoreg_restart_changes accepts them.  With BLMVM's quasi-Newton memory
recycled between phases (-tao_blmvm_recycle, the default), a resumed run starts that memory
afresh, so it follows a slightly different path from an uninterrupted one; with
-tao_blmvm_recycle 0 every phase is a fresh restart and the resumed run is the
uninterrupted one.
"""
import hashlib
import json
import os
import tempfile

import numpy as np

from .. import output
from ..errors import InputError
from ..inverse.state import RegistrationState
from ..parallel import on_root

VERSION = 1
NAME = "checkpoint.h5"
# state fields kept as attributes of the file, and as datasets
ATTRS = ("cycle", "phase", "cycle_start_objective", "n_nodes", "n_tets", "force_scale", "forward_solves",
         "adjoint_solves", "load_model")
ARRAYS = ("labels", "E", "force_nodes", "forces", "coefficients", "nu")
# what a checkpoint of an earlier version, of nodal loads only, lacks
DEFAULTS = {"load_model": "nodal"}


# settings a restart may change without a word: they change no number of the run
HARMLESS = ("label_names",)


def settings_record(settings):
    """{name: repr(value)} of every field of a settings dataclass, nested ones by their own
    names (RegistrationSettings.replace's names): what a checkpoint records of its run."""
    from dataclasses import fields, is_dataclass

    out = {}
    for f in fields(settings):
        v = getattr(settings, f.name)
        if is_dataclass(v):
            out.update(settings_record(v))
        elif f.name not in HARMLESS:
            out[f.name] = repr(v)
    return out


def changed_settings(recorded, settings):
    """'name saved -> now' for each setting that differs from a checkpoint's record."""
    now = settings_record(settings)
    return [f"{k} {recorded.get(k, '(none)')} -> {now.get(k, '(none)')}"
            for k in sorted(set(recorded) | set(now)) if recorded.get(k) != now.get(k)]


def saver(comm, folder, settings=None):
    """The registration's on_phase_end hook (called on every rank): rank 0 writes the state
    to folder/checkpoint.h5, and an error there is raised on every rank (collective)."""
    path = os.path.join(folder, NAME)
    record = settings_record(settings) if settings is not None else {}

    def save(state):
        def write_it():
            # the command line claimed the folder before any work; a library caller has not
            output.claim(folder)
            write(path, state, record)

        on_root(comm, write_it)

    return save


def checksum(values, settings):
    """SHA-256 of a checkpoint's content: its attributes, arrays, records and settings."""
    h = hashlib.sha256()
    for k in ATTRS:
        h.update(f"{k}={_canonical(values[k])!r};".encode())
    for k in ARRAYS:
        a = np.ascontiguousarray(values[k])
        h.update(f"{k}:{a.dtype.str}:{a.shape};".encode())
        h.update(a.tobytes())
    h.update(json.dumps([values["history"], values["reasons"], settings], sort_keys=True).encode())
    return h.hexdigest()


def _canonical(v):
    """An attribute as the same Python value whether it came from memory or from HDF5."""
    if isinstance(v, (str, bytes)):
        return v.decode() if isinstance(v, bytes) else v
    if isinstance(v, (int, np.integer)):
        return int(v)
    return float(v)


def _content(state):
    v = {k: getattr(state, k) for k in ATTRS}
    v.update({k: np.asarray(getattr(state, k)) for k in ARRAYS})
    v.update(history=json.loads(json.dumps(state.history)), reasons=json.loads(json.dumps(state.reasons)))
    return v


def write(path, state, settings=None):
    """Rank 0: the state (and the run's settings record) into path: written under a fresh
    temporary name in its folder, read back and checked, then renamed into place."""
    import h5py

    settings = settings or {}
    values = _content(state)
    digest = checksum(values, settings)
    output.check_room(path, output.hdf5_bytes([values[k] for k in ARRAYS]) + len(json.dumps(state.history)))
    fd, tmp = tempfile.mkstemp(prefix=f".{os.path.basename(path)}.", suffix=".tmp",
                               dir=os.path.dirname(path) or ".")
    os.close(fd)  # h5py reopens the name mkstemp created (O_EXCL: a regular file of ours)
    try:
        with h5py.File(tmp, "w") as h5:
            h5.attrs.update(version=VERSION, sha256=digest, **{k: getattr(state, k) for k in ATTRS})
            for k in ARRAYS:
                h5[k] = getattr(state, k)
            h5["history"] = json.dumps(state.history)
            h5["reasons"] = json.dumps(state.reasons)
            h5["settings"] = json.dumps(settings)
        output.fsync(tmp)
        read(tmp, what=f"checkpoint {path} as written")  # checks the checksum
        os.replace(tmp, path)
    except (OSError, InputError) as exc:
        why = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise InputError(f"cannot write checkpoint {path}: {why} (is the disk full or a file size limit "
                         f"set?)") from None
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def read(path, what=None):
    """Rank 0: the RegistrationState in a checkpoint, with the settings record of its run
    (state.settings); a clear error for a missing, corrupt, damaged or foreign file."""
    import h5py

    what = what or f"checkpoint {path}"
    if not os.path.isfile(path):
        raise InputError(f"checkpoint {path} does not exist (-taoreg_restart)")
    try:
        with h5py.File(path, "r") as h5:
            if h5.attrs.get("version") != VERSION:
                raise InputError(f"{path} is not a taoreg checkpoint (or of another version)")
            values = {k: h5.attrs[k] if k in h5.attrs else DEFAULTS[k] for k in ATTRS}
            values.update({k: h5[k][()] for k in ARRAYS if k in h5})
            history, reasons = json.loads(h5["history"][()]), json.loads(h5["reasons"][()])
            settings = json.loads(h5["settings"][()]) if "settings" in h5 else {}
            if "sha256" in h5.attrs:
                content = dict(values, history=history, reasons=reasons)
                content.update({k: np.asarray(values[k]) for k in ARRAYS})
                if checksum(content, settings) != h5.attrs["sha256"]:
                    raise InputError(f"{what} is damaged: its content does not match its checksum")
            # JSON keys are strings: the labels of the history's E and RMS become ints again
            values["history"] = [dict(e, E={int(k): v for k, v in e["E"].items()},
                                      rms_by_organ={int(k): v for k, v in e["rms_by_organ"].items()})
                                 for e in history]
            values["reasons"] = [tuple(r) for r in reasons]
    except InputError:
        raise
    except Exception as exc:  # h5py raises OSError, KeyError, ... for damaged files
        raise InputError(f"cannot read checkpoint {path}: {str(exc).splitlines()[0] if str(exc) else 'corrupt'}") from None
    for k in ("cycle", "n_nodes", "n_tets", "forward_solves", "adjoint_solves"):
        values[k] = int(values[k])
    values.update(phase=str(values["phase"]), load_model=str(values["load_model"]),
                  cycle_start_objective=float(values["cycle_start_objective"]),
                  force_scale=float(values["force_scale"]))
    return RegistrationState(**values, source=f"checkpoint {path}", settings=settings)
