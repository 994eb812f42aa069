"""-taoreg_mode apply: a finished registration applied to another image, label map or point
set, as transformix or antsApplyTransforms do (taoreg.imaging.apply, through the functions
that made the registration's own outputs).  The options are read, every one given checked
used, the output names checked and the output folder claimed before anything is read;
rank 0 reads, resamples and writes the files as one staged set; every rank returns.
"""
import os
import time

from ..errors import InputError
from ..parallel import bcast_on_root, on_root, print0

# kind -> (the input option, the output-name option, how messages call it, the interpolator by default)
KINDS = {"image": ("apply_image", "warped_image", "image", "linear"),
         "labels": ("apply_labels", "warped_labels", "label map", "nearest"),
         "landmarks": ("apply_landmarks", "moved_landmarks", "landmarks", None)}


def run_apply(comm, opts, check_output):
    """Resample the -taoreg_apply_image / _labels, carry the -taoreg_apply_landmarks, through
    the -taoreg_transform result, into -taoreg_output; returns the exit status (0).
    check_output: the modes' claim of the output folder (taoreg.app.modes.check_output)."""
    t0 = time.perf_counter()
    source, folder, quiet = opts["transform"], opts["output"], opts["quiet"]
    interpolator, default = opts["interpolator"], opts["default_value"]
    given = {kind: (opts[path], opts[name]) for kind, (path, name, _, _) in KINDS.items()}
    given = {kind: (path, name) for kind, (path, name) in given.items() if path is not None}
    opts.check_used()
    if source is None:
        raise InputError("-taoreg_mode apply needs -taoreg_transform FOLDER (a registration's result folder) or "
                         "FILE (its transform.h5 or displacement.nii.gz)", collective=True)
    if not given:
        raise InputError("nothing to apply the result to: give -taoreg_apply_image, -taoreg_apply_labels or "
                         "-taoreg_apply_landmarks", collective=True)
    names = [name for _, name in given.values()]
    if len(set(names)) != len(names):
        raise InputError(f"two outputs of the same name {names}: set -taoreg_warped_image, -taoreg_warped_labels "
                         f"or -taoreg_moved_landmarks", collective=True)
    from ..imaging import apply as A

    for kind, (_, name) in given.items():
        on_root(comm, A.check_name, name, "landmarks" if kind == "landmarks" else "image", KINDS[kind][1])
    on_root(comm, refuse_replacing, source, folder, names)
    check_output(comm, folder, checkpoints=False)
    written = bcast_on_root(comm, apply_all, source, folder, given, interpolator, default)
    if not quiet:
        print0(comm, f"taoreg: applied {source} ({comm.size} rank(s)): wrote {folder}/: {', '.join(written)} "
                     f"({time.perf_counter() - t0:.1f} s)")
    return 0


def refuse_replacing(source, folder, names):
    """Rank 0: refuse outputs that would replace a file of the result folder applied (its
    set, listed in its summary.json, must stay as the registration wrote it)."""
    if os.path.isdir(source) and os.path.isdir(folder) and os.path.samefile(source, folder):
        there = [n for n in names if os.path.lexists(os.path.join(folder, n))]
        if there:
            raise InputError(f"`output` {folder} is the result folder applied, and {there[0]} there is the "
                             f"registration's: choose another `output` or another name")


def apply_all(source, folder, given, interpolator, default):
    """Rank 0: read the map, apply it to each input, write the outputs; the names written."""
    from ..imaging import apply as A

    rmap = A.read_map(source)
    images, points = [], []
    for kind, (path, name) in given.items():
        if kind == "landmarks":
            points.append((name, *A.move_points(rmap, path)))
            continue
        how = interpolator or KINDS[kind][3]
        warp = A.warp_image if kind == "image" else A.warp_labels
        images.append((name, warp(rmap, path, how, default), KINDS[kind][2], how))
    return A.write_applied(folder, images, points)
