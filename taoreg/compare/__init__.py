"""The seed's Table 1 on phantoms with known truth: landmark errors inside the prostate (and
dense errors, Dice, surface distances, folding, run time) for the identity ("rigid": the
bones are aligned), SimpleITK Demons on images whose prostate is replaced by its mean
intensity (as the seed did), SimpleITK B-spline free-form deformation, and taoreg.  Every
method is judged only through its displacement field in ITK's convention.

The command line is taoreg.compare.cli (python -m taoreg.compare -options_file options/compare.opts).
"""
import csv
import json
import os
import subprocess
import sys
import time

import numpy as np

PROSTATE = 2
ORGANS = (2, 3, 4)
NAMES = {1: "tissue", 2: "prostate", 3: "bladder", 4: "rectum", 5: "bone"}
METHODS = ("identity", "demons", "bspline", "taoreg")
# taoreg's runs: the options each adds to the taoreg options file ({folder}: the case's).
# taoreg_neohookean (the finite-strain material) is asked for by name: not among the default
# methods, as it takes several times as long.  taoreg_image adds the image term (the
# reference intensities); taoreg_pairs the landmark pairs, left out one at a time
# (PAIRS_METHOD: one run per landmark, scored at the landmark it did not see).
TAOREG_RUNS = {"taoreg": (), "taoreg_neohookean": ("-taoreg_material", "neohookean"),
               "taoreg_image": ("-taoreg_reference_image", "{folder}/reference_image.nii.gz"),
               "taoreg_pairs": ()}
PAIRS_METHOD = "taoreg_pairs"
ALL_METHODS = METHODS + tuple(m for m in TAOREG_RUNS if m not in METHODS)


# ---------------------------------------------------------------- metrics of one field
def evaluate(field, case):
    """Every metric of one method's field on one case (a dict of loaded images and points)."""
    from ..imaging import metrics

    out = {}
    errors = metrics.landmark_errors(field, case["landmarks_reference"], case["landmarks_moving"])
    out["landmark_errors_mm"] = [float(e) for e in errors]
    dense = metrics.dense_error(field, case["true_field"], case["prostate_mask"])
    out["dense_prostate_mean_mm"], out["dense_prostate_max_mm"] = dense["mean"], dense["max"]
    warped = metrics.warp_labels(case["moving_labels"], field)
    for organ in ORGANS:
        sd = metrics.surface_distances(warped, case["reference_labels"], organ)
        out[f"dice_{organ}"] = metrics.dice(warped, case["reference_labels"], organ)
        out[f"surface_mean_mm_{organ}"], out[f"surface_p95_mm_{organ}"] = sd["mean"], sd["p95"]
    jac = metrics.jacobian_stats(field)
    out["min_jacobian"], out["folded_fraction"] = jac["min_det"], jac["folded_fraction"]
    return out


def load_case(folder):
    import SimpleITK as sitk

    from ..imaging.io import read_image, read_labels
    from ..imaging.landmarks import read_landmarks

    ref_labels, _ = read_labels(os.path.join(folder, "reference_labels.nii.gz"), "reference labels")
    mov_labels, _ = read_labels(os.path.join(folder, "moving_labels.nii.gz"), "moving labels")
    case = dict(folder=folder, reference_labels=ref_labels, moving_labels=mov_labels,
                reference_image=read_image(os.path.join(folder, "reference_image.nii.gz"), "reference image"),
                moving_image=read_image(os.path.join(folder, "moving_image.nii.gz"), "moving image"),
                true_field=sitk.Cast(read_image(os.path.join(folder, "true_displacement.nii.gz"),
                                                "true displacement"), sitk.sitkVectorFloat64),
                prostate_mask=sitk.Cast(ref_labels == PROSTATE, sitk.sitkUInt8))
    case["landmarks_moving"], _ = read_landmarks(os.path.join(folder, "landmarks_moving.csv"))
    case["landmarks_reference"], _ = read_landmarks(os.path.join(folder, "landmarks_reference.csv"))
    return case


# ---------------------------------------------------------------- methods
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
    m.update(landmark_errors_mm=errors, inverted_elements=int(max(x["inverted_elements"] for x in extras)),
             stop_reason="; ".join(x["stop_reason"] for x in extras), seconds=float(np.mean(seconds)),
             runs=len(errors))
    return m


def taoreg_extras(folder, case_dir):
    """What a taoreg run says of itself beyond its field: the FE map's inverted elements and
    smallest det(I + grad u), the estimated E ratio of the prostate to the tissue, the RMS
    surface distance reached, its stop reason."""
    with open(os.path.join(folder, "summary.json")) as fh:
        s = json.load(fh)
    with open(os.path.join(case_dir, "truth.json")) as fh:
        truth = json.load(fh)
    true_E = truth["E"]
    E = s["E"]
    return dict(inverted_elements=s["map"]["inverted_elements"], fe_min_jacobian=s["map"]["min_jacobian"],
                E_ratio=E["2"] / E["1"], true_E_ratio=true_E.get("2", true_E["default"]) / true_E["default"],
                surface_rms_mm=max(s["surface_rms_mm"].values()), stop_reason=s["stop_reason"])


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


# ---------------------------------------------------------------- driver
def compare_cases(comm, folder, seeds=(1, 2, 3), scale=1.0, spacing=(1.0, 1.0, 2.0), truth_mesh_size=3.0,
                  landmarks=4, methods=METHODS, taoreg_options="options/compare_taoreg.opts", reuse=True,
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


def case_folder(folder, variant, seed):
    """The folder of one case: caseSEED for the clean variant, VARIANTSEED for the others."""
    return os.path.join(folder, f"case{seed}" if variant == "clean" else f"{variant}{seed}")


def make_case(comm, folder, variant, seed, scale, spacing, truth_mesh_size, landmarks, reuse, log):
    """One phantom case made in its folder (or the one there reused), loaded."""
    from ..phantom.case import make_phantom

    case_dir = case_folder(folder, variant, seed)
    if not (reuse and os.path.exists(os.path.join(case_dir, "truth.json"))):
        make_phantom(comm, case_dir, seed=seed, scale=scale, spacing=spacing, h=truth_mesh_size,
                     n_landmarks=landmarks, variant=variant, log=log)
    return load_case(case_dir)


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


def variant_table(rows, methods, variants):
    """One row per variant: each method's mean landmark and dense errors inside the prostate,
    and taoreg's against the better of the two intensity-based baselines, with its inverted
    elements and estimated E ratio."""
    baselines = [m for m in ("demons", "bspline") if m in methods]
    head = ["variant"] + [f"{m} landmarks / dense (mm)" for m in methods]
    if "taoreg" in methods and baselines:
        head += ["taoreg / best baseline, landmarks", "taoreg / best baseline, dense"]
    runs = [m for m in methods if m in TAOREG_RUNS]
    for m in runs:
        head += [f"{m} inverted elements (max)", f"{m} E_prostate/E_tissue estimated (truth)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for v in variants:
        sel = {m: [r for r in rows if r["variant"] == v and r["method"] == m] for m in methods}
        lm = {m: float(np.mean([e for r in sel[m] for e in r["landmark_errors_mm"]])) for m in methods}
        de = {m: float(np.mean([r["dense_prostate_mean_mm"] for r in sel[m]])) for m in methods}
        cells = [v] + [f"{lm[m]:.2f} / {de[m]:.2f}" for m in methods]
        if "taoreg" in methods and baselines:
            cells += [f"{lm['taoreg'] / min(lm[b] for b in baselines):.2f}",
                      f"{de['taoreg'] / min(de[b] for b in baselines):.2f}"]
        for m in runs:
            t = [r for r in sel[m] if "inverted_elements" in r]  # a field given without its run has no extras
            cells += [str(max(r["inverted_elements"] for r in t)) if t else "-",
                      ", ".join(f"{r['E_ratio']:.2f} ({r['true_E_ratio']:.2f})" for r in t) or "-"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def seed_table(rows, methods, seeds):
    """The seed's Table 1 layout: rows are cases and landmarks with averages, columns methods (mm)."""
    by = {(r["case"], r["method"]): r for r in rows}
    header = "| case | landmark | " + " | ".join(methods) + " |"
    lines = [header, "|" + "---|" * (len(methods) + 2)]
    allerr = {m: [] for m in methods}
    for seed in seeds:
        n = len(by[(seed, methods[0])]["landmark_errors_mm"])
        for k in range(n):
            cells = [f"{by[(seed, m)]['landmark_errors_mm'][k]:.2f}" for m in methods]
            lines.append(f"| {seed if k == 0 else ''} | {k + 1} | " + " | ".join(cells) + " |")
        cells = [f"**{np.mean(by[(seed, m)]['landmark_errors_mm']):.2f}**" for m in methods]
        lines.append("| | average | " + " | ".join(cells) + " |")
        for m in methods:
            allerr[m] += by[(seed, m)]["landmark_errors_mm"]
    lines.append("| all | average | " + " | ".join(f"**{np.mean(allerr[m]):.2f}**" for m in methods) + " |")
    lines.append("| all | max | " + " | ".join(f"{np.max(allerr[m]):.2f}" for m in methods) + " |")
    return "\n".join(lines)


def summary_table(rows, methods):
    """Averages over the cases of the other metrics, one row per method."""
    keys = [("dense_prostate_mean_mm", "dense error in prostate, mean (mm)", "{:.2f}"),
            ("dense_prostate_max_mm", "dense error in prostate, max (mm)", "{:.2f}"),
            ("dice_2", "Dice prostate", "{:.3f}"), ("dice_3", "Dice bladder", "{:.3f}"),
            ("dice_4", "Dice rectum", "{:.3f}"),
            ("surface_mean_mm_3", "bladder surface distance, mean (mm)", "{:.2f}"),
            ("min_jacobian", "min Jacobian determinant", "{:.3f}"),
            ("folded_fraction", "folded fraction of voxels", "{:.5f}"), ("seconds", "run time (s)", "{:.1f}")]
    lines = ["| method | " + " | ".join(k[1] for k in keys) + " |", "|" + "---|" * (len(keys) + 1)]
    for m in methods:
        sel = [r for r in rows if r["method"] == m]
        lines.append(f"| {m} | " + " | ".join(fmt.format(np.mean([r[k] for r in sel]) if k != "min_jacobian"
                                                            else np.min([r[k] for r in sel])) for k, _, fmt in keys)
                     + " |")
    return "\n".join(lines)


def write_outputs(folder, rows, methods, seeds, variants=("clean",)):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(folder, exist_ok=True)
    flat = []
    for r in rows:
        for k, e in enumerate(r["landmark_errors_mm"]):
            flat.append(dict(variant=r.get("variant", "clean"), case=r["case"], method=r["method"], landmark=k + 1,
                             landmark_error_mm=e, **{k2: v for k2, v in r.items()
                                                     if k2 not in ("landmark_errors_mm", "case", "method", "variant")}))
    tmp = os.path.join(folder, ".compare.csv.tmp")
    fieldnames = list(dict.fromkeys(k for f in flat for k in f))
    with open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fieldnames)
        w.writeheader()
        w.writerows(flat)
    os.replace(tmp, os.path.join(folder, "compare.csv"))
    for r in rows:
        r.setdefault("variant", "clean")
    text = ("### Inside the prostate, per variant (means over the cases)\n\n" + variant_table(rows, methods, variants)
            + "\n")
    for v in variants:
        sel = [r for r in rows if r["variant"] == v]
        text += (f"\n### {v}: landmark error inside the prostate (mm), the seed's Table 1 layout\n\n"
                 + seed_table(sel, methods, seeds)
                 + f"\n\n### {v}: other metrics (averages over the cases; min Jacobian: the smallest)\n\n"
                 + summary_table(sel, methods) + "\n")
    tmp = os.path.join(folder, ".compare.md.tmp")
    with open(tmp, "w") as fh:
        fh.write(text)
    os.replace(tmp, os.path.join(folder, "compare.md"))
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    errs = [[e for r in rows if r["method"] == m for e in r["landmark_errors_mm"]] for m in methods]
    axes[0].boxplot(errs, labels=methods)
    axes[0].set_ylabel("landmark error in the prostate (mm)")
    dense = [[r["dense_prostate_mean_mm"] for r in rows if r["method"] == m] for m in methods]
    axes[1].boxplot(dense, labels=methods)
    axes[1].set_ylabel("mean dense error in the prostate (mm)")
    fig.suptitle(f"{len(variants)} variants x {len(seeds)} phantom cases")
    fig.tight_layout()
    fig.savefig(os.path.join(folder, ".compare.png.tmp.png"), dpi=90)
    plt.close(fig)
    os.replace(os.path.join(folder, ".compare.png.tmp.png"), os.path.join(folder, "compare.png"))
    return text
