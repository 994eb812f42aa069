"""-taoreg_mode apply: a finished registration applied to another image, label map or point
set, as transformix or antsApplyTransforms do (taoreg.imaging.apply, through the functions
that made the registration's own outputs).  The options are read, every one given checked
used, the output names checked and the output folder claimed before anything is read;
rank 0 reads, resamples and writes the files as one staged set, with apply.json (what was
run: taoreg.app.provenance's record, the files written and their SHA-256, how each was
resampled); every rank returns.

The interpolator and the default value are the image's: a label map is always resampled
nearest, 0 outside (so they are refused as unused when no image is given).
"""
import os
import time

from ..errors import InputError
from ..imaging.inputs import CSV_SYSTEMS
from ..parallel import bcast_on_root, on_root, print0
from .checkpoint import input_record
from .provenance import run_provenance

# kind -> (the input option, the output-name option, how messages call it)
KINDS = {"image": ("apply_image", "warped_image", "image"),
         "labels": ("apply_labels", "warped_labels", "label map"),
         "landmarks": ("apply_landmarks", "moved_landmarks", "landmarks")}
# The files of a registration's result folder besides those its summary.json lists.
REGISTRATION_OWN = ("summary.json", "taoreg.log", "options_used.opts")


def run_apply(comm, opts, check_output):
    """Resample the -taoreg_apply_image / _labels, carry the -taoreg_apply_landmarks, through
    the -taoreg_transform result, into -taoreg_output; returns the exit status (0).
    check_output: the modes' claim of the output folder (taoreg.app.modes.check_output)."""
    t0 = time.perf_counter()
    source, folder, quiet = opts["transform"], opts["output"], opts["quiet"]
    given = {kind: (opts[path], opts[name]) for kind, (path, name, _) in KINDS.items()}
    given = {kind: (path, name) for kind, (path, name) in given.items() if path is not None}
    how = dict(interpolator=opts["interpolator"], default=opts["default_value"]) if "image" in given else {}
    how["series"] = tuple(opts["dicom_series"]) if {"image", "labels"} & set(given) else ()
    how["system"] = opts["csv_coordinates"] if "landmarks" in given else CSV_SYSTEMS[0]
    opts.check_used()
    if source is None:
        raise InputError("-taoreg_mode apply needs -taoreg_transform FOLDER (a registration's result folder) or "
                         "FILE (its transform.h5 or displacement.nii.gz)", collective=True)
    if not given:
        raise InputError("nothing to apply the result to: give -taoreg_apply_image, -taoreg_apply_labels or "
                         "-taoreg_apply_landmarks", collective=True)
    from ..imaging import apply as A

    names = [name for _, name in given.values()]
    if len(set(names + [A.RECORD])) != len(names) + 1:
        raise InputError(f"two outputs of the same name {names + [A.RECORD]} (apply.json is the run's record): set "
                         f"-taoreg_warped_image, -taoreg_warped_labels or -taoreg_moved_landmarks", collective=True)
    for kind, (_, name) in given.items():
        on_root(comm, A.check_name, name, "landmarks" if kind == "landmarks" else "image", KINDS[kind][1])
    on_root(comm, refuse_replacing, source, folder, names + [A.RECORD])
    maps = on_root(comm, A.map_files, source)
    check_output(comm, folder, checkpoints=False)
    inputs = on_root(comm, input_record, [*zip(("transform", "transform FE map"), maps or (None, None)),
                                          *((KINDS[kind][2], path) for kind, (path, _) in given.items())])
    provenance = run_provenance(comm, opts, inputs)
    written = bcast_on_root(comm, apply_all, source, folder, given, how, provenance)
    if not quiet:
        print0(comm, f"taoreg: applied {source} ({comm.size} rank(s)): wrote {folder}/: {', '.join(written)} "
                     f"({time.perf_counter() - t0:.1f} s)")
    return 0


def refuse_replacing(source, folder, names):
    """Rank 0: refuse outputs that would replace a registration's file: in a result folder,
    the files its summary.json lists, and summary.json, taoreg.log, options_used.opts; in
    the result folder applied without that list, any file it holds (its set must stay as
    the registration wrote it).  An earlier apply's outputs may be replaced."""
    from ..imaging.apply import summary_files

    if not os.path.isdir(folder):
        return
    listed = summary_files(folder)
    own = set(listed) | (set(REGISTRATION_OWN) if os.path.lexists(os.path.join(folder, "summary.json")) else set())
    strict = not listed and os.path.isdir(source) and os.path.samefile(source, folder)
    there = [n for n in names if n in own or (strict and os.path.lexists(os.path.join(folder, n)))]
    if there:
        raise InputError(f"`output` {folder} is a registration's result folder, and {there[0]} there is the "
                         f"registration's: choose another `output` or another name")


def apply_all(source, folder, given, how, provenance):
    """Rank 0: read the map, apply it to each input, write the outputs with apply.json (what
    was run: provenance's record, and per output its input, interpolator and fill value);
    the names written."""
    from ..imaging import apply as A

    rmap = A.read_map(source)
    images, points, outputs = [], [], {}
    for kind, (path, name) in given.items():
        outputs[name] = {"from": os.path.abspath(path), "kind": KINDS[kind][2]}
        if kind == "landmarks":
            points.append((name, *A.move_points(rmap, path, how["system"])))
            outputs[name]["csv_coordinates"] = how["system"]
            continue
        if kind == "image":
            image, fill = A.warp_image(rmap, path, how["interpolator"], how["default"], how["series"])
            interpolator = how["interpolator"]
        else:
            image, fill, interpolator = A.warp_labels(rmap, path, how["series"]), 0.0, A.LABELS_INTERPOLATOR
        images.append((name, image, KINDS[kind][2], interpolator))
        outputs[name].update(interpolator=interpolator, default_value=fill)
    record = {"transform": os.path.abspath(source), "outputs": outputs,
              "provenance": {k: v for k, v in provenance.record.items() if k != "options_file"}}
    return A.write_applied(folder, images, points, how["system"], record)
