"""The baselines' tuning sweep: each intensity-based method run over a small grid of its
main settings on tuning cases (phantom seeds apart from the comparison's), scored by the
error inside the prostate, the comparison's own criterion.

    score(setting) = mean over the tuning cases of (mean landmark error + mean dense error)
                     inside the prostate (mm)

The best setting of each method becomes its default (taoreg.compare.baselines.DEFAULTS, by
hand: the README records the sweep's table and the choice), so that taoreg is compared with
baselines tuned on the same criterion it is judged by, and on other cases than the ones it is
judged on.  Serial; the command line runs it with its tune option (see taoreg.compare.cli).
"""
import json
import os

import numpy as np

__all__ = ["GRIDS", "tune_cases", "tune_baselines", "sweep_table"]

# The settings swept, per method: the regularization and the effort of each.
GRIDS = {
    # the field smoothing (Demons' regularizer) and the iterations per level
    "demons": [dict(smoothing_sigma=s, iterations=its)
               for s in (1.0, 2.0, 3.0, 4.5) for its in ((100, 50, 25), (300, 150, 75))],
    # the control-point spacing (B-spline's regularizer)
    "bspline": [dict(mesh_size_mm=m) for m in (8.0, 12.0, 20.0, 30.0)],
}


def tune_baselines(cases, methods=("demons", "bspline"), grids=None, log=print):
    """Run each setting of each method's grid on every case; returns the rows
    [{method, setting, case, landmarks_mm, dense_mm, seconds}] and the best setting per method.

    cases: {name: case dict (taoreg.compare.cases.load_case)}."""
    from .run import run_method
    from .score import evaluate

    grids = grids or GRIDS
    rows = []
    for method in methods:
        for setting in grids[method]:
            for name, case in cases.items():
                field, seconds = run_method(method, case, None, log, **setting)
                m = evaluate(field, case)
                rows.append(dict(method=method, setting=setting, case=name,
                                 landmarks_mm=float(np.mean(m["landmark_errors_mm"])),
                                 dense_mm=float(m["dense_prostate_mean_mm"]), seconds=seconds))
                log(f"tune: {method} {_text(setting)} on {name}: landmarks {rows[-1]['landmarks_mm']:.3f} mm, "
                    f"dense {rows[-1]['dense_mm']:.3f} mm, {seconds:.1f} s")
    return rows, best_settings(rows)


def _score(rows):
    return float(np.mean([r["landmarks_mm"] + r["dense_mm"] for r in rows]))


def _text(setting):
    return ", ".join(f"{k} {v}" for k, v in setting.items())


def best_settings(rows):
    """{method: the setting of the lowest score}."""
    best = {}
    for method in dict.fromkeys(r["method"] for r in rows):
        mine = [r for r in rows if r["method"] == method]
        settings = list({json.dumps(r["setting"], sort_keys=True): r["setting"] for r in mine}.values())
        best[method] = min(settings, key=lambda s: _score([r for r in mine if r["setting"] == s]))
    return best


def sweep_table(rows, best):
    """Markdown: one row per method and setting, its mean errors and time over the cases."""
    lines = ["| method | setting | landmarks (mm) | dense (mm) | score | time per case (s) |",
             "|---|---|---|---|---|---|"]
    for method in dict.fromkeys(r["method"] for r in rows):
        mine = [r for r in rows if r["method"] == method]
        for key in dict.fromkeys(json.dumps(r["setting"], sort_keys=True) for r in mine):
            sel = [r for r in mine if json.dumps(r["setting"], sort_keys=True) == key]
            setting = sel[0]["setting"]
            mark = "**" if setting == best[method] else ""
            lines.append(f"| {method} | {mark}{_text(setting)}{mark} | {np.mean([r['landmarks_mm'] for r in sel]):.2f} "
                         f"| {np.mean([r['dense_mm'] for r in sel]):.2f} | {_score(sel):.2f} "
                         f"| {np.mean([r['seconds'] for r in sel]):.0f} |")
    return "\n".join(lines)


def write_sweep(folder, rows, best, cases):
    """tune.md (the table and the cases) and tune.json (rows and best settings), staged."""
    os.makedirs(folder, exist_ok=True)
    text = (f"### The baselines' tuning sweep (cases {', '.join(cases)}; best in bold)\n\n"
            + sweep_table(rows, best) + "\n")
    for name, content in (("tune.md", text), ("tune.json", json.dumps(dict(rows=rows, best=best), indent=1))):
        tmp = os.path.join(folder, f".{name}.tmp")
        with open(tmp, "w") as fh:
            fh.write(content)
        os.replace(tmp, os.path.join(folder, name))
    return text


def tune_cases(comm, folder, seeds, scale, spacing, truth_mesh_size, landmarks, methods, reuse, variants, log=print):
    """Make (or reuse) the tuning cases in folder, sweep each baseline among methods over them
    (the others have nothing to tune), write tune.md and tune.json; returns the markdown table."""
    from ..errors import InputError
    from .cases import case_folder, make_case
    from .run import check_request

    check_request(comm, methods, variants)
    methods = [m for m in methods if m in GRIDS]
    if not methods:
        raise InputError(f"`methods`: nothing to tune; the sweep has settings for {', '.join(GRIDS)}",
                         collective=True)
    cases = {}
    for variant in variants:
        for seed in seeds:
            name = os.path.basename(case_folder(folder, variant, seed))
            cases[name] = make_case(comm, folder, variant, seed, scale, spacing, truth_mesh_size, landmarks,
                                    reuse, log)
    rows, best = tune_baselines(cases, methods, log=log)
    return write_sweep(folder, rows, best, list(cases))
