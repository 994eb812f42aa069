"""The comparison's outputs: its markdown tables (per variant, the seed's Table 1 layout, the
other metrics), compare.csv (one row per case, method and landmark) and compare.png (the
errors' box plots), each written to a temporary name and moved into place.
"""
import csv
import os

import numpy as np

from .taoreg_runs import TAOREG_RUNS


# after an estimated E ratio whose prostate E the data did not determine (E_determined False)
UNDETERMINED_MARK = " n.d."


def variant_table(rows, methods, variants):
    """One row per variant: each method's mean landmark and dense errors inside the prostate,
    and taoreg's against the better of the two intensity-based baselines, with its inverted
    elements and estimated E ratio (UNDETERMINED_MARK after one the data did not determine)."""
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
                      ", ".join(f"{r['E_ratio']:.2f}{UNDETERMINED_MARK if r.get('E_determined') is False else ''} "
                                f"({r['true_E_ratio']:.2f})" for r in t) or "-"]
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
