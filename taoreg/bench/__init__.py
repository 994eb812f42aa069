"""Benchmarks: `python -m taoreg.bench [NAME ...]` prints markdown tables and writes them to a file.

Each measurement runs in its own process (under mpirun for more than one rank), so that
peak memory is that of the case alone.  Options (PETSc options database, prefix -bench_):
-bench_sizes (numbers of tetrahedra), -bench_ranks, -bench_output (markdown file).
"""
import json
import os
import platform
import subprocess
import sys
import time

import numpy as np

CACHE = os.path.join("out", "bench", "meshes")


def machine():
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}"


def box_mesh_cached(n_tets, log=print):
    """An unstructured gmsh mesh of a 100 mm cube with a 30 mm spherical inclusion of about
    n_tets tetrahedra, cached as .npz (meshing 1M tetrahedra takes half a minute)."""
    from ..mesh.tetmesh import make_mesh

    h = (4.47e6 / n_tets) ** (1.0 / 3.0)  # h = 1 mm gives 4.47M tetrahedra
    path = os.path.join(CACHE, f"box_{n_tets}.npz")
    if not os.path.exists(path):
        from ..mesh import cad

        log(f"meshing about {n_tets} tetrahedra (h = {h:.2f} mm) ...")
        m = cad.box_with_inclusion(100.0, 30.0, h)
        os.makedirs(CACHE, exist_ok=True)
        np.savez(path + ".tmp.npz", points=m.points, tets=m.tets, regions=m.regions)
        os.replace(path + ".tmp.npz", path)
    d = np.load(path)
    return make_mesh(d["points"], d["tets"], d["regions"], source=f"box {n_tets}")


def run_case(module, args, ranks=1, timeout=7200):
    """Run `python -m module args` on `ranks` ranks; return the JSON object it prints last."""
    cmd = [sys.executable, "-m", module, *map(str, args)]
    if ranks > 1:
        cmd = ["mpirun", "--oversubscribe", "-n", str(ranks), *cmd]
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)
    for line in reversed(r.stdout.splitlines()):
        if line.startswith("{"):
            return json.loads(line)
    raise RuntimeError(f"benchmark case failed: {' '.join(cmd)}\n{r.stdout[-2000:]}\n{r.stderr[-4000:]}")


def interleaved_medians(fns, budget=10.0, least=3, most=15):
    """Median times of the callables fns, timed in alternation round by round (so that the
    machine's drifts, tens of percent here, fall on all of them alike), with as many rounds
    as fit in about `budget` seconds, between `least` and `most`."""
    times = [[] for _ in fns]
    rounds = 0
    while rounds < least or (rounds < most and sum(map(sum, times)) * (rounds + 1) / rounds <= budget):
        for fn, ts in zip(fns, times):
            t0 = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t0)
        rounds += 1
    return [float(np.median(ts)) for ts in times]


def option(opts, options, name):
    """The value (a string) of -bench_NAME in the PETSc options `opts`, its default that of
    `options`, a benchmark's OPTIONS table of (name, default, help)."""
    default = next(d for n, d, _ in options if n == name)
    return opts.getString(name, default)


def table(header, rows):
    """A markdown table from a header list and rows of already formatted cells."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)
