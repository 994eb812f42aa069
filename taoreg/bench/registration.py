"""Registration benchmark: the demo phantom registered end to end (meshing included) with
the default solver at several mesh sizes, and with the other solver configurations, on 1 and
2 ranks, at the first size; beside SimpleITK's B-spline and Demons on the same images.  Then
a clinical-size case (options/phantom_large.opts: about 2 M voxels, a full bladder) at the
defaults on 1 and 2 ranks, and SimpleITK's B-spline on it in the same run.

python -m taoreg.bench registration [-bench_registration_mesh_sizes 4,2.8] [-bench_registration_cycles 10]
    [-bench_registration_configs all|NAME;NAME] [-bench_registration_large_ranks 1,2]
"""
import json
import os
import subprocess
import sys
import time

from ..app.modes import NOT_PHYSICAL
from .common import option, table

# The -bench_ options of this benchmark: name, default, help (python -m taoreg.bench -help lists them).
OPTIONS = (
    ("registration_mesh_sizes", "4,2.8", "mesh sizes (mm) of the demo registration"),
    ("registration_cycles", "10", "alternate_cycles of each registration"),
    ("registration_configs", "all", "solver configurations at the first size: all, or NAME;NAME"),
    ("registration_large_ranks", "1,2", "ranks of the runs on the clinical-size case (0: not run)"),
)
LARGE_PHANTOM = "options/phantom_large.opts"
LARGE_FOLDER = "out/bench/large"


DEFAULT = "default: factor, lagged through E phases"
CONFIGS = {
    # name: (ranks, extra options)
    DEFAULT: (1, []),
    "factor, refactored at every E": (1, ["-taoreg_lag_pc", "0"]),
    "CG+GAMG, kept through E phases": (1, ["-options_file", "options/gamg.opts"]),
    "CG+GAMG, rebuilt at every E": (1, ["-options_file", "options/gamg.opts", "-taoreg_lag_pc", "0"]),
    "default on 2 ranks (MUMPS)": (2, []),
}


TIMEOUT_S = 1800  # one configuration that fails or hangs is reported, the others still run


def ensure_phantom(folder, options="options/phantom.opts"):
    if not os.path.exists(os.path.join(folder, "truth.json")):
        r = subprocess.run([sys.executable, "-m", "taoreg.phantom", "-options_file", options,
                            "-phantom_output", folder], capture_output=True, text=True)
        if r.returncode:
            raise RuntimeError(r.stderr)


def run_taoreg(folder, out, mesh_size, cycles, ranks, extra):
    """One registration of the phantom in `folder` with the demo's options (mesh_size,
    cycles None: the defaults'); its summary with the wall time, or dict(failed=reason)."""
    sizes = [] if mesh_size is None else ["-taoreg_mesh_size", str(mesh_size)]
    cycles = [] if cycles is None else ["-taoreg_alternate_cycles", str(cycles)]
    cmd = [sys.executable, "-m", "taoreg", "-options_file", "options/demo.opts",
           "-taoreg_moving_labels", f"{folder}/moving_labels.nii.gz",
           "-taoreg_reference_labels", f"{folder}/reference_labels.nii.gz",
           "-taoreg_moving_image", f"{folder}/moving_image.nii.gz",
           "-taoreg_landmarks", f"{folder}/landmarks_moving.csv",
           *sizes, *cycles, "-taoreg_output", out, "-taoreg_quiet", *extra]
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
    if ranks > 1:
        cmd = ["mpirun", "--oversubscribe", "-n", str(ranks), *cmd]
        env["OMP_NUM_THREADS"] = "1"  # one core per rank
    t0 = time.perf_counter()
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=TIMEOUT_S)
    except subprocess.TimeoutExpired:
        return dict(failed=f"no result within {TIMEOUT_S} s")
    wall = time.perf_counter() - t0
    if r.returncode and r.returncode != NOT_PHYSICAL:  # a folded map is a result: its row says so
        lines = r.stderr.strip().splitlines() or [f"exit status {r.returncode}"]
        return dict(failed=lines[-1][:200])
    with open(os.path.join(out, "summary.json")) as fh:
        s = json.load(fh)
    s["wall_s"] = wall
    return s


def landmark_error(moved, folder):
    """Mean distance (mm) of the landmarks in the file `moved` (a run's landmarks.csv, or the
    moving landmarks themselves for the identity) to their true positions."""
    import numpy as np

    from ..imaging.landmarks import read_landmarks

    a, _ = read_landmarks(moved)
    b, _ = read_landmarks(os.path.join(folder, "landmarks_reference.csv"))
    return float(np.linalg.norm(a - b, axis=1).mean())


def main(opts):
    sizes = [float(h) for h in option(opts, OPTIONS, "registration_mesh_sizes").split(",")]
    cycles = int(option(opts, OPTIONS, "registration_cycles"))
    chosen = option(opts, OPTIONS, "registration_configs")
    names = [n for n in CONFIGS if chosen == "all" or n in chosen.split(";")]
    folder = "out/bench/phantom"
    ensure_phantom(folder)
    # the default at every size; the other configurations at the first (the demo's) size
    runs = [(DEFAULT, h) for h in sizes] + [(n, sizes[0]) for n in names if n != DEFAULT]
    rows, split = [], []
    for name, mesh_size in runs:
        ranks, extra = CONFIGS[name]
        print(f"registration: {name}, mesh size {mesh_size:g} ...", file=sys.stderr, flush=True)
        out = f"out/bench/registration/{len(rows)}"
        s = run_taoreg(folder, out, mesh_size, cycles, ranks, extra)
        if "failed" in s:
            rows.append([name, ranks, f"{mesh_size:g}", f"failed: {s['failed']}"] + [""] * 9)
            continue
        t, sv = s["timing"], s["solver"]
        rms = max(s["surface_rms_mm"].values())
        moved = landmark_error(os.path.join(out, "landmarks.csv"), folder)
        rows.append([name, s["ranks"], f"{mesh_size:g}", f"{s['mesh_quality']['tetrahedra']:,}",
                     f"{s['wall_s']:.1f}", s["iterations"], f"{s['forward_solves']}+{s['adjoint_solves']}",
                     sv["setups"], sv["iterations"], f"{rms:.3f}", f"{moved:.3f}",
                     f"{s['peak_rss_mb']:.0f}", s["inverted_elements"]])
        split.append([name, f"{s['mesh_quality']['tetrahedra']:,}", f"{t['input_and_meshing_s']:.1f}",
                      f"{t['distance_maps_s']:.1f}", f"{t['setup_s']:.1f}", f"{t['optimization_s']:.1f}",
                      f"{sv['setup_s']:.1f}", f"{sv['solve_s']:.1f}", f"{t['output_s']:.1f}"])
    base = []
    from ..compare import evaluate, load_case
    from ..compare import baselines

    case = load_case(folder)
    for method, fn in (("SimpleITK B-spline", lambda: baselines.bspline(case["reference_image"], case["moving_image"])),
                       ("SimpleITK Demons", lambda: baselines.demons(case["reference_image"], case["moving_image"],
                                                                     case["moving_labels"], replace_label=2,
                                                                     reference_labels=case["reference_labels"]))):
        print(f"registration: {method} ...", file=sys.stderr, flush=True)
        field, seconds = fn()
        m = evaluate(field, case)
        base.append([method, f"{seconds:.1f}", f"{sum(m['landmark_errors_mm']) / len(m['landmark_errors_mm']):.3f}",
                     f"{m['dice_3']:.3f}"])
    out = [f"### Registration of the demo phantom (wall time of the whole command, meshing included; "
           f"{cycles} cycles)", "",
           table(["configuration", "ranks", "-taoreg_mesh_size", "tets", "wall (s)", "iterations",
                  "forward+adjoint solves", "factorizations / PC set-ups", "CG iterations",
                  "worst organ RMS (mm)", "mean landmark error (mm)", "peak RSS, all ranks (MB)",
                  "inverted elements"], rows), "",
           "Time split (s); the solver's set-ups and solves are part of the optimization:", "",
           table(["configuration", "tets", "images + meshing", "distance maps", "set-up", "optimization",
                  "of which set-ups", "of which solves", "output"], split),
           "", "The same images with the intensity-based baselines (same run; their time is the "
           "registration alone, without reading the images). The identity's mean landmark error is "
           f"{landmark_error(os.path.join(folder, 'landmarks_moving.csv'), folder):.3f} mm.", "",
           table(["method", "time (s)", "mean landmark error (mm)", "Dice bladder"], base)]
    ranks = [int(r) for r in option(opts, OPTIONS, "registration_large_ranks").split(",") if int(r) > 0]
    if ranks:
        out += ["", large_case(ranks)]
    return "\n".join(out)


def large_case(ranks):
    """The clinical-size phantom at taoreg's defaults (the demo's roles: bone fixed, loads on
    the bladder and rectum) on each number of ranks, and SimpleITK's B-spline at its defaults
    on the same images, one after the other in this run: a markdown section."""
    import SimpleITK as sitk

    from ..compare import evaluate, load_case
    from ..compare import baselines

    ensure_phantom(LARGE_FOLDER, LARGE_PHANTOM)
    size = sitk.ReadImage(os.path.join(LARGE_FOLDER, "moving_labels.nii.gz")).GetSize()
    case = load_case(LARGE_FOLDER)
    print("registration: large case, SimpleITK B-spline ...", file=sys.stderr, flush=True)
    field, bspline_s = baselines.bspline(case["reference_image"], case["moving_image"])
    m = evaluate(field, case)
    bspline_err = sum(m["landmark_errors_mm"]) / len(m["landmark_errors_mm"])
    rows, walls = [], {}
    for r in ranks:
        print(f"registration: large case, taoreg on {r} rank(s) ...", file=sys.stderr, flush=True)
        out = f"out/bench/registration/large_{r}"
        s = run_taoreg(LARGE_FOLDER, out, None, None, r, [])
        if "failed" in s:
            rows.append([f"taoreg, {r} rank(s)", f"failed: {s['failed']}"] + [""] * 9)
            continue
        walls[r] = s["wall_s"]
        t, sv = s["timing"], s["solver"]
        rows.append([f"taoreg, {r} rank(s)", f"{s['mesh_quality']['tetrahedra']:,}", f"{s['wall_s']:.1f}",
                     f"{s['wall_s'] / bspline_s:.2f}", f"{t['input_and_meshing_s']:.1f}", f"{t['optimization_s']:.1f}",
                     s["iterations"], f"{sv['pc']} ({sv['setups']} set-ups)", f"{s['peak_rss_mb'] / 1024:.2f}",
                     f"{landmark_error(os.path.join(out, 'landmarks.csv'), LARGE_FOLDER):.3f}",
                     s["inverted_elements"]])
    rows.append(["SimpleITK B-spline", "", f"{bspline_s:.1f}", "1.00", "", "", "", "", "",
                 f"{bspline_err:.3f}", ""])
    speedup = (f" 2 ranks are {walls[1] / walls[2]:.2f}x as fast as 1." if 1 in walls and 2 in walls else "")
    return "\n".join([
        f"### The clinical-size case ({LARGE_PHANTOM}: images {size[0]} x {size[1]} x {size[2]}, "
        f"{size[0] * size[1] * size[2] / 1e6:.2f} M voxels), at the defaults", "",
        "Wall time of the whole command (reading, meshing, registration, output) against SimpleITK's "
        "B-spline at its defaults (registration alone) in the same run; peak RSS summed over the ranks. "
        f"The identity's mean landmark error is "
        f"{landmark_error(os.path.join(LARGE_FOLDER, 'landmarks_moving.csv'), LARGE_FOLDER):.3f} mm.{speedup}", "",
        table(["method", "tets", "wall (s)", "/ B-spline", "images + meshing (s)", "optimization (s)",
               "iterations", "solver", "peak RSS (GB)", "mean landmark error (mm)", "inverted elements"], rows)])
