"""taoreg's runs in the comparison, as a user runs them: the command line (python -m taoreg)
on a case's files, with the options file of the comparison's taoreg runs and what each run
adds (TAOREG_RUNS); what a run says of itself beyond its field (its summary.json); and the
leave-one-out runs of taoreg_pairs.  Each run's output goes to a subfolder of the case's.
"""
import json
import os
import subprocess
import sys
import time

import numpy as np

from .score import evaluate

NAMES = {1: "tissue", 2: "prostate", 3: "bladder", 4: "rectum", 5: "bone"}
# taoreg's runs: the options each adds to the taoreg options file ({folder}: the case's).
# taoreg_neohookean (the finite-strain material) is asked for by name: not among the default
# methods, as it takes several times as long.  taoreg_image adds the image term (the
# reference intensities); taoreg_pairs the landmark pairs, left out one at a time
# (PAIRS_METHOD: one run per landmark, scored at the landmark it did not see).
TAOREG_RUNS = {"taoreg": (), "taoreg_neohookean": ("-taoreg_material", "neohookean"),
               "taoreg_image": ("-taoreg_reference_image", "{folder}/reference_image.nii.gz"),
               "taoreg_pairs": ()}
PAIRS_METHOD = "taoreg_pairs"
# the options file of the comparison's taoreg runs (-compare_taoreg_options)
TAOREG_OPTIONS = "options/compare_taoreg.opts"


def leave_one_out(case, taoreg_options, log):
    """taoreg_pairs on one case: for each landmark k a run whose landmark pairs are all the
    others (moving points and their true reference positions), in folder/taoreg_pairs/leftK.
    Returns the row's metrics: landmark_errors_mm the error at each landmark left out, the
    other metrics and the run's extras the mean over the runs (the extremes: the worst of any
    run: inverted elements and folded voxels the most, Jacobians the smallest),
    seconds the mean time of a run."""
    from ..imaging.landmarks import write_landmarks
    from ..imaging.metrics import landmark_errors

    folder = case["folder"]
    mov, ref = case["landmarks_moving"], case["landmarks_reference"]
    errors, metrics, extras, seconds = [], [], [], []
    for k in range(len(mov)):
        name = os.path.join(PAIRS_METHOD, f"left{k + 1}")
        out = os.path.join(folder, name)
        os.makedirs(out, exist_ok=True)
        keep = [i for i in range(len(mov)) if i != k]
        files = [os.path.join(out, f"pairs_{w}.csv") for w in ("moving", "reference")]
        write_landmarks(files[0], mov[keep])
        write_landmarks(files[1], ref[keep])
        field, t = run_taoreg(folder, taoreg_options, log, name, extra=("-taoreg_landmark_pairs", ",".join(files)))
        errors.append(float(landmark_errors(field, ref[k:k + 1], mov[k:k + 1])[0]))
        metrics.append(evaluate(field, case))
        extras.append(taoreg_extras(out, folder))
        seconds.append(t)
    # the worst case of any run for the extremes, the mean for the rest
    pick = {"min_jacobian": min, "folded_fraction": max, "dense_prostate_max_mm": max}
    m = {key: float(pick.get(key, np.mean)([x[key] for x in metrics])) for key in metrics[0]
         if key != "landmark_errors_mm"}
    m["fe_min_jacobian"] = float(min(x["fe_min_jacobian"] for x in extras))
    m.update({key: float(np.mean([x[key] for x in extras])) for key in ("E_ratio", "true_E_ratio", "surface_rms_mm")})
    known = [x["E_determined"] for x in extras if x.get("E_determined") is not None]
    m["E_determined"] = all(known) if known else None  # in every run
    m.update(landmark_errors_mm=errors, inverted_elements=int(max(x["inverted_elements"] for x in extras)),
             stop_reason="; ".join(x["stop_reason"] for x in extras), seconds=float(np.mean(seconds)),
             runs=len(errors))
    return m


def taoreg_extras(folder, case_dir):
    """What a taoreg run says of itself beyond its field: the FE map's inverted elements and
    smallest det(I + grad u), the estimated E ratio of the prostate to the tissue, the RMS
    surface distance reached, its stop reason; E_determined: whether the data determined the
    prostate's E (summary.json's `determined`; None: not estimated, or a summary without it)."""
    with open(os.path.join(folder, "summary.json")) as fh:
        s = json.load(fh)
    with open(os.path.join(case_dir, "truth.json")) as fh:
        truth = json.load(fh)
    true_E = truth["E"]
    E = s["E"]
    return dict(inverted_elements=s["map"]["inverted_elements"], fe_min_jacobian=s["map"]["min_jacobian"],
                E_ratio=E["2"] / E["1"], true_E_ratio=true_E.get("2", true_E["default"]) / true_E["default"],
                surface_rms_mm=max(s["surface_rms_mm"].values()), stop_reason=s["stop_reason"],
                E_determined=(s.get("determined") or {}).get("2"))


def run_taoreg(folder, options_file, log, method="taoreg", extra=()):
    """taoreg as a user runs it: the command line on the case's label images, with the
    options of TAOREG_RUNS[method] (a method's name, or a subfolder of a method's) and
    `extra` after the options file's; its output in folder/method."""
    import SimpleITK as sitk

    out = os.path.join(folder, method)
    f = lambda name: os.path.join(folder, name)  # noqa: E731
    cmd = [sys.executable, "-m", "taoreg", "-taoreg_moving_labels", f("moving_labels.nii.gz"),
           "-taoreg_reference_labels", f("reference_labels.nii.gz"), "-taoreg_moving_image",
           f("moving_image.nii.gz"), "-taoreg_landmarks", f("landmarks_moving.csv"), "-taoreg_fixed_labels", "5",
           "-taoreg_label_names", ",".join(f"{k}:{v}" for k, v in NAMES.items()), "-taoreg_output", out,
           "-taoreg_quiet"]
    if options_file:
        cmd += ["-options_file", options_file]
    cmd += [a.format(folder=folder) for a in TAOREG_RUNS.get(method, ())] + list(extra)
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    if r.returncode == 3:  # stopped early on a solver failure, its best result written: score what a user gets
        log(f"compare: taoreg stopped early on {folder}: {r.stderr.strip().splitlines()[-1] if r.stderr.strip() else ''}")
    elif r.returncode == 4:  # written, but its map inverts elements: scored, and its inverted elements counted
        log(f"compare: taoreg's map on {folder} inverts elements (not physically valid)")
    elif r.returncode != 0:
        from ..errors import TaoregError

        last = r.stderr.strip().splitlines()[-1] if r.stderr.strip() else f"exit status {r.returncode}"
        raise TaoregError(f"taoreg failed on {folder}: {last}")
    field = sitk.Cast(sitk.ReadImage(os.path.join(out, "displacement.nii.gz")), sitk.sitkVectorFloat64)
    return field, seconds
