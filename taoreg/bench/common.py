"""What the benchmarks share: the machine's description, a measurement run in its own process
(under mpirun for more than one rank) that prints its result as JSON, timings interleaved
round by round, a benchmark's -bench_ options with their defaults, and markdown tables."""
import json
import os
import platform
import subprocess
import sys
import time

import numpy as np


def machine():
    """The machine the benchmarks ran on: its CPU model, its cores and the Python version."""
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
