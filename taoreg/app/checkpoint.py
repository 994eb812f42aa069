"""checkpoint.h5: the state of a registration after each phase, and reading it back to resume.

The state (taoreg.inverse.state.RegistrationState) is independent of the partition, so a
run can resume on any number of ranks.  Rank 0 writes it under a fresh temporary name
(created exclusively, so that nothing planted there, a symlink say, is written through),
reads it back and checks its SHA-256 before renaming it into place: a killed run leaves the
previous checkpoint intact, and a write that the disk or a file size limit cut short (h5py
swallows the error at close) is refused rather than kept.  Saving is collective (every rank
calls the hook after each phase): an error writing it ends every rank with the same line
and exit status, not the one rank that writes.  The checksum is compulsory and checked
again on restart.  The file also records the run's settings and the SHA-256 of each of its
input files (`inputs`: {role: {"path", "sha256"}}, e.g. "reference labels"), and a restart
with other settings or other inputs is refused, naming them, unless -taoreg_restart_changes
accepts them.  A checkpoint of version 1 (no inputs recorded) is refused with a message
saying so.  A temporary file a killed write left (.checkpoint.h5.*.tmp) is removed by the
next run that holds the folder (remove_stale).  With BLMVM's quasi-Newton memory recycled
between phases (-tao_blmvm_recycle, the default), a resumed run starts that memory afresh,
so it follows a slightly different path from an uninterrupted one; with
-tao_blmvm_recycle 0 every phase is a fresh restart and the resumed run is the
uninterrupted one.
"""
import hashlib
import json
import os
import re
import stat

import numpy as np

from .. import output
from ..errors import InputError
from ..inverse.state import RegistrationState
from ..parallel import on_root

VERSION = 2  # 2: the inputs' SHA-256 recorded, the checksum compulsory
NAME = "checkpoint.h5"
# write()'s temporary names (output.temporary_for(".../checkpoint.h5"): .checkpoint.h5.XXXXXXXX.tmp)
TEMPORARY = re.compile(r"\.checkpoint\.h5\.[a-z0-9_]+\.tmp\Z")
# state fields kept as attributes of the file, and as datasets
ATTRS = ("cycle", "phase", "cycle_start_objective", "n_nodes", "n_tets", "force_scale", "forward_solves",
         "adjoint_solves", "load_model")
ARRAYS = ("labels", "E", "force_nodes", "forces", "coefficients", "nu")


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


def input_record(files):
    """Rank 0: {role: {"path": path, "sha256": its SHA-256}} of a run's input files, given as
    (role, path) pairs (None paths left out); a folder (a DICOM series) gets the SHA-256 of
    the sorted list of its files' names and SHA-256 (folder_sha256); a file that cannot be
    read, or is not a regular file (a FIFO, a device: reading it would not end), gets None
    (reading it later says why)."""
    record = {}
    for role, path in files:
        if path is None:
            continue
        try:
            mode = os.stat(path).st_mode
            digest = output.sha256(path) if stat.S_ISREG(mode) else folder_sha256(path) if stat.S_ISDIR(mode) else None
        except (OSError, ValueError):
            digest = None
        record[role] = {"path": str(path), "sha256": digest}
    return record


def folder_sha256(folder):
    """The SHA-256 of the lines 'NAME SHA-256' of a folder's regular files (not followed
    through a link; sub-folders not entered), sorted by name."""
    names = sorted(n for n in os.listdir(folder) if stat.S_ISREG(os.lstat(os.path.join(folder, n)).st_mode))
    text = "".join(f"{n} {output.sha256(os.path.join(folder, n))}\n" for n in names)
    return hashlib.sha256(text.encode("utf-8", "surrogateescape")).hexdigest()


def changed_inputs(recorded, now):
    """'ROLE PATH changed' (or 'added', 'not given') for each input whose content differs from
    a checkpoint's record (one unreadable now is left to its reader)."""
    out = []
    for role in sorted(set(recorded) | set(now)):
        old, new = recorded.get(role), now.get(role)
        if old is None:
            out.append(f"{role} {new['path']} added")
        elif new is None:
            out.append(f"{role} {old['path']} not given")
        elif new["sha256"] is not None and new["sha256"] != old.get("sha256"):
            out.append(f"{role} {new['path']} changed")
    return out


def saver(comm, folder, settings=None, inputs=None, results_bytes=None):
    """The registration's on_phase_end hook (called on every rank): rank 0 writes the state
    to folder/checkpoint.h5, and an error there is raised on every rank (collective).
    settings: the run's settings (recorded); inputs: input_record's (rank 0);
    results_bytes(state): an upper bound of the bytes of the run's results for the mesh of
    the state, checked against the folder's free space after the first checkpoint (the
    mesh is known only then; the run can then resume once space is freed)."""
    path = os.path.join(folder, NAME)
    record = settings_record(settings) if settings is not None else {}
    first = [True]

    def save(state):
        def write_it():
            # the command line claimed the folder before any work; a library caller has not
            output.claim(folder)
            write(path, state, record, inputs)
            if first[0] and results_bytes is not None:
                check_results_room(folder, path, results_bytes(state), state)
            first[0] = False

        on_root(comm, write_it)

    return save


def check_results_room(folder, path, need, state):
    """Rank 0: refuse a folder whose free space cannot hold `need` bytes of results."""
    import shutil

    free = shutil.disk_usage(folder).free
    if need > free:
        raise InputError(f"the results of this mesh ({state.n_nodes} nodes, {state.n_tets} tetrahedra) need about "
                         f"{need / 2**20:.0f} MB, and the output folder {folder} has {free / 2**20:.0f} MB free: "
                         f"free some space, then resume with `restart` {path}")


def remove_stale(folder):
    """Rank 0, holding the folder: remove the temporary files a killed write() left there
    (regular files of write()'s temporary names only: a symlink of that name is left)."""
    for name in os.listdir(folder):
        p = os.path.join(folder, name)
        if TEMPORARY.match(name) and stat.S_ISREG(os.lstat(p).st_mode):
            os.remove(p)


def checksum(values, settings, inputs):
    """SHA-256 of a checkpoint's content: its attributes, arrays, records, settings and inputs."""
    h = hashlib.sha256()
    for k in ATTRS:
        h.update(f"{k}={_canonical(values[k])!r};".encode())
    for k in ARRAYS:
        a = np.ascontiguousarray(values[k])
        h.update(f"{k}:{a.dtype.str}:{a.shape};".encode())
        h.update(a.tobytes())
    h.update(json.dumps([values["history"], values["reasons"], settings, inputs], sort_keys=True).encode())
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


def write(path, state, settings=None, inputs=None):
    """Rank 0: the state (and the run's settings and inputs records) into path: written under
    a fresh temporary name in its folder, read back and checked, then renamed into place."""
    import h5py

    settings, inputs = settings or {}, inputs or {}
    values = _content(state)
    digest = checksum(values, settings, inputs)
    output.check_room(path, output.hdf5_bytes([values[k] for k in ARRAYS]) + len(json.dumps(state.history))
                      + len(json.dumps([settings, inputs])))
    # h5py reopens the name mkstemp created (O_EXCL: a regular file of ours)
    tmp = output.temporary_for(path)
    try:
        with h5py.File(tmp, "w") as h5:
            h5.attrs.update(version=VERSION, sha256=digest, **{k: getattr(state, k) for k in ATTRS})
            for k in ARRAYS:
                h5[k] = getattr(state, k)
            h5["history"] = json.dumps(state.history)
            h5["reasons"] = json.dumps(state.reasons)
            h5["settings"] = json.dumps(settings)
            h5["inputs"] = json.dumps(inputs)
        read(tmp, what=f"checkpoint {path} as written")  # checks the checksum
        output.put_in_place(tmp, path, public=False)  # a checkpoint stays private (mkstemp's 0o600)
    except (OSError, InputError) as exc:
        why = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise InputError(f"cannot write checkpoint {path}: {why} (is the disk full or a file size limit "
                         f"set?)") from None
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def read(path, what=None):
    """Rank 0: the RegistrationState in a checkpoint, with the settings and inputs records of
    its run (state.settings, state.inputs); one clear line for a missing, foreign, damaged or
    earlier version's file."""
    import h5py

    what = what or f"checkpoint {path}"
    if not os.path.isfile(path):
        raise InputError(f"checkpoint {path} {'is not a file' if os.path.lexists(path) else 'does not exist'} "
                         f"(`restart`)")

    def damaged(why):
        return InputError(f"{what} is damaged or not a taoreg checkpoint ({why})")

    try:
        with h5py.File(path, "r") as h5:
            _check_layout(h5, what, damaged)
            values = {k: h5.attrs[k] for k in ATTRS}
            values.update({k: h5[k][()] for k in ARRAYS})
            history, reasons, settings, inputs = (_json(h5[k][()], k) for k in RECORDS)
            content = dict(values, history=history, reasons=reasons)
            content.update({k: np.asarray(values[k]) for k in ARRAYS})
            if checksum(content, settings, inputs) != _canonical(h5.attrs["sha256"]):
                raise InputError(f"{what} is damaged: its content does not match its checksum")
            # JSON keys are strings: the labels of the history's E and RMS become ints again
            values["history"] = [dict(e, E={int(k): v for k, v in e["E"].items()},
                                      rms_by_organ={int(k): v for k, v in e["rms_by_organ"].items()})
                                 for e in history]
            values["reasons"] = [tuple(r) for r in reasons]
        for k in ("cycle", "n_nodes", "n_tets", "forward_solves", "adjoint_solves"):
            values[k] = int(values[k])
        values.update(phase=_canonical(values["phase"]), load_model=_canonical(values["load_model"]),
                      cycle_start_objective=float(values["cycle_start_objective"]),
                      force_scale=float(values["force_scale"]))
    except InputError:
        raise
    except _Unreadable as exc:
        raise damaged(str(exc)) from None
    except Exception as exc:  # h5py raises OSError, KeyError, ...; numpy TypeError, ValueError for odd values
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        # h5py's "Unable to open file (file signature not found)" -> "HDF5: unable to open file: ..."
        first = re.sub(r"^Unable to (.*?) \((.*)\)$", r"HDF5: unable to \1: \2", first)
        raise damaged(first) from None
    return RegistrationState(**values, source=f"checkpoint {path}", settings=settings, inputs=inputs)


RECORDS = ("history", "reasons", "settings", "inputs")  # JSON text datasets


def _check_layout(h5, what, damaged):
    """Rank 0, before reading a checkpoint's h5py.File h5: refuse an earlier or foreign
    version, a file without its checksum or one of its fields, and a field that is not a
    dataset stored in the file itself (damaged(why): the error to raise)."""
    import h5py

    version = h5.attrs.get("version")
    if version == 1:
        raise InputError(f"{what} was written by an earlier taoreg (checkpoint version 1), which did not "
                         f"record its inputs, so a restart cannot check them: run again without `restart`")
    if version != VERSION:
        raise InputError(f"{what} is not a taoreg checkpoint "
                         f"({'no version' if version is None else f'version {version!r}'}; this taoreg "
                         f"reads version {VERSION})")
    if "sha256" not in h5.attrs:
        raise damaged("it has no checksum")
    missing = [k for k in ATTRS if k not in h5.attrs] + [k for k in (*ARRAYS, *RECORDS) if k not in h5]
    if missing:
        raise damaged(f"it has no {missing[0]}")
    for k in (*ARRAYS, *RECORDS):  # data in this file alone: HDF5 would read other files' too
        if not isinstance(h5.get(k, getlink=True), h5py.HardLink) or not isinstance(h5[k], h5py.Dataset) \
                or h5[k].external or h5[k].is_virtual:
            raise damaged(f"its {k} is not a dataset stored in it (an external link, external or "
                          f"virtual storage)")


class _Unreadable(Exception):
    pass


def _json(raw, name):
    """A JSON record of a checkpoint (its text as HDF5 gives it)."""
    try:
        raw = raw.tobytes() if isinstance(raw, np.void) else raw
        text = raw.decode("utf-8") if isinstance(raw, bytes) else str(raw)
        return json.loads(text)
    except UnicodeDecodeError:
        raise _Unreadable(f"its {name} record is not UTF-8 text") from None
    except ValueError:
        raise _Unreadable(f"its {name} record is not JSON") from None
