"""The comparison's driver: the methods (the baselines and taoreg's runs), the request
checked, each case made or reused, each method run (or its field reused) and scored, and
the outputs written.  Serial: taoreg itself may run on more ranks.
"""
import json
import os

import numpy as np

from .cases import PROSTATE, make_case
from .score import evaluate
from .table import write_outputs
from .taoreg_runs import PAIRS_METHOD, TAOREG_OPTIONS, TAOREG_RUNS, leave_one_out, run_taoreg, taoreg_extras

METHODS = ("identity", "demons", "bspline", "taoreg")
ALL_METHODS = METHODS + tuple(m for m in TAOREG_RUNS if m not in METHODS)


def run_method(method, case, taoreg_options, log, **settings):
    """(field, seconds) of one method on one case; settings: a baseline's, over its DEFAULTS."""
    from . import baselines

    if method == "identity":
        return baselines.identity(case["reference_image"])
    if method == "demons":
        return baselines.demons(case["reference_image"], case["moving_image"], case["moving_labels"],
                                replace_label=PROSTATE, reference_labels=case["reference_labels"], **settings)
    if method == "bspline":
        return baselines.bspline(case["reference_image"], case["moving_image"], **settings)
    if method in TAOREG_RUNS:
        return run_taoreg(case["folder"], taoreg_options, log, method)
    raise ValueError(method)


def compare_cases(comm, folder, seeds=(1, 2, 3), scale=1.0, spacing=(1.0, 1.0, 2.0), truth_mesh_size=3.0,
                  landmarks=4, methods=METHODS, taoreg_options=TAOREG_OPTIONS, reuse=True,
                  variants=("clean",), log=print):
    """Make the phantom cases (one per variant and seed) in folder, run every method on each,
    score them, and write compare.csv, compare.md and compare.png; returns the markdown tables.

    Serial.  variants: names of taoreg.phantom.case.VARIANTS; taoreg_options: the options
    file of the taoreg runs; reuse: keep cases and fields already in the folder."""
    from ..errors import InputError

    check_request(comm, methods, variants)
    if taoreg_options and not os.path.isfile(taoreg_options):
        raise InputError(f"`taoreg_options`: {taoreg_options} does not exist", collective=True)
    rows = []
    for variant in variants:
        for seed in seeds:
            rows += compare_case(comm, folder, variant, seed, scale, spacing, truth_mesh_size, landmarks,
                                 methods, taoreg_options, reuse, log)
    return write_outputs(folder, rows, methods, seeds, variants)


def check_request(comm, methods, variants, allowed=ALL_METHODS):
    """Refuse unknown methods or variants, and more than one rank."""
    from ..errors import InputError
    from ..phantom.case import VARIANTS

    bad = [m for m in methods if m not in allowed]
    if bad:
        raise InputError(f"`methods`: unknown method(s) {', '.join(bad)} (choose from {', '.join(allowed)})",
                         collective=True)
    bad = [v for v in variants if v not in VARIANTS]
    if bad:
        raise InputError(f"`variants`: unknown variant(s) {', '.join(bad)} (choose from {', '.join(VARIANTS)})",
                         collective=True)
    if comm.size > 1:
        raise InputError("taoreg.compare runs serially (taoreg itself can run on more ranks)", collective=True)


def compare_case(comm, folder, variant, seed, scale, spacing, truth_mesh_size, landmarks, methods,
                 taoreg_options, reuse, log):
    """The rows of one case: the case made (or reused), each method run (or its field reused) and scored."""
    import SimpleITK as sitk

    from ..imaging.io import write_image

    case = make_case(comm, folder, variant, seed, scale, spacing, truth_mesh_size, landmarks, reuse, log)
    case_dir = case["folder"]
    rows = []
    for method in methods:
        field_path = os.path.join(case_dir, f"field_{method}.nii.gz")
        time_path = os.path.join(case_dir, f"field_{method}.json")
        if method == PAIRS_METHOD:
            rows.append(pairs_row(case, variant, seed, taoreg_options, reuse, log))
            continue
        if reuse and os.path.exists(field_path) and os.path.exists(time_path):
            field = sitk.Cast(sitk.ReadImage(field_path), sitk.sitkVectorFloat64)
            with open(time_path) as fh:
                seconds = json.load(fh)["seconds"]
        else:
            log(f"compare: {variant} case {seed}: {method} ...")
            field, seconds = run_method(method, case, taoreg_options, log)
            write_image(field, field_path)
            with open(time_path, "w") as fh:
                json.dump({"seconds": seconds}, fh)
        m = evaluate(field, case)
        m.update(case=seed, variant=variant, method=method, seconds=seconds)
        if method in TAOREG_RUNS:
            m.update(taoreg_extras(os.path.join(case_dir, method), case_dir))
        rows.append(m)
        log(f"compare: {variant} case {seed}: {method:8s} landmarks {np.mean(m['landmark_errors_mm']):.3f} mm, "
            f"dense {m['dense_prostate_mean_mm']:.3f} mm, Dice prostate {m['dice_2']:.3f}, "
            f"folded {m['folded_fraction']:.4f}, {seconds:.1f} s")
    return rows


def pairs_row(case, variant, seed, taoreg_options, reuse, log):
    """The row of taoreg_pairs on one case (leave_one_out), kept in field_taoreg_pairs.json."""
    path = os.path.join(case["folder"], f"field_{PAIRS_METHOD}.json")
    if reuse and os.path.exists(path):
        with open(path) as fh:
            m = json.load(fh)
    else:
        log(f"compare: {variant} case {seed}: {PAIRS_METHOD} (each landmark left out in turn) ...")
        m = leave_one_out(case, taoreg_options, log)
        with open(path + ".tmp", "w") as fh:
            json.dump(m, fh)
        os.replace(path + ".tmp", path)
    m.update(case=seed, variant=variant, method=PAIRS_METHOD)
    log(f"compare: {variant} case {seed}: {PAIRS_METHOD} left-out landmarks {np.mean(m['landmark_errors_mm']):.3f} mm "
        f"over {m['runs']} runs, dense {m['dense_prostate_mean_mm']:.3f} mm, {m['seconds']:.1f} s a run")
    return m
