"""checkpoint.h5: the state of a registration after each phase, and reading it back to resume.

The state (taoreg.inverse.state.RegistrationState) is independent of the partition, so a
run can resume on any number of ranks.  Rank 0 writes it under a temporary name and renames
it, so a killed run leaves the previous checkpoint intact.  With BLMVM's quasi-Newton memory
recycled between phases (-tao_blmvm_recycle, the default), a resumed run starts that memory
afresh, so it follows a slightly different path from an uninterrupted one; with
-tao_blmvm_recycle 0 every phase is a fresh restart and the resumed run is the uninterrupted
one.
"""
import json
import os

from .. import output
from ..errors import InputError
from ..inverse.state import RegistrationState

VERSION = 1
NAME = "checkpoint.h5"
# state fields kept as attributes of the file, and as datasets
ATTRS = ("cycle", "phase", "cycle_start_objective", "n_nodes", "n_tets", "force_scale", "forward_solves",
         "adjoint_solves", "load_model")
ARRAYS = ("labels", "E", "force_nodes", "forces", "coefficients")
# what a checkpoint of an earlier version, of nodal loads only, lacks
DEFAULTS = {"load_model": "nodal"}


def saver(comm, folder):
    """The registration's on_phase_end hook: rank 0 writes the state to folder/checkpoint.h5
    (making the folder at the first phase, so that a run refused early leaves nothing)."""
    path = os.path.join(folder, NAME)

    def save(state):
        if comm.rank == 0:
            output.make_folder(folder)
            write(path, state)

    return save


def write(path, state):
    """Rank 0: the state into path, under a temporary name renamed at the end."""
    import h5py

    tmp = os.path.join(os.path.dirname(path) or ".", f".{os.path.basename(path)}.tmp")
    with h5py.File(tmp, "w") as h5:
        h5.attrs.update(version=VERSION, **{k: getattr(state, k) for k in ATTRS})
        for k in ARRAYS:
            h5[k] = getattr(state, k)
        h5["history"] = json.dumps(state.history)
        h5["reasons"] = json.dumps(state.reasons)
    os.replace(tmp, path)


def read(path):
    """Rank 0: the RegistrationState in a checkpoint; a clear error for a missing, corrupt or
    foreign file."""
    import h5py

    if not os.path.isfile(path):
        raise InputError(f"checkpoint {path} does not exist (-taoreg_restart)")
    try:
        with h5py.File(path, "r") as h5:
            if h5.attrs.get("version") != VERSION:
                raise InputError(f"{path} is not a taoreg checkpoint (or of another version)")
            values = {k: h5.attrs[k] if k in h5.attrs else DEFAULTS[k] for k in ATTRS}
            values.update({k: h5[k][()] for k in ARRAYS if k in h5})
            # JSON keys are strings: the labels of the history's E and RMS become ints again
            values["history"] = [dict(e, E={int(k): v for k, v in e["E"].items()},
                                      rms_by_organ={int(k): v for k, v in e["rms_by_organ"].items()})
                                 for e in json.loads(h5["history"][()])]
            values["reasons"] = [tuple(r) for r in json.loads(h5["reasons"][()])]
    except InputError:
        raise
    except Exception as exc:  # h5py raises OSError, KeyError, ... for damaged files
        raise InputError(f"cannot read checkpoint {path}: {str(exc).splitlines()[0] if str(exc) else 'corrupt'}") from None
    for k in ("cycle", "n_nodes", "n_tets", "forward_solves", "adjoint_solves"):
        values[k] = int(values[k])
    values.update(phase=str(values["phase"]), load_model=str(values["load_model"]),
                  cycle_start_objective=float(values["cycle_start_objective"]),
                  force_scale=float(values["force_scale"]))
    return RegistrationState(**values, source=f"checkpoint {path}")
