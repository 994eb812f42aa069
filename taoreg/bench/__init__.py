"""Benchmarks: `python -m taoreg.bench [NAME ...]` prints markdown tables and writes them to a file.

Each measurement runs in its own process (under mpirun for more than one rank), so that
peak memory is that of the case alone.  Options (PETSc options database, prefix -bench_):
-bench_sizes (numbers of tetrahedra), -bench_ranks, -bench_output (markdown file).

- common: the machine, a case in its own process, interleaved timings, options, tables;
- meshes: the cached box meshes;
- forward, gradient, registration, dataterms: the benchmarks, each with its OPTIONS, its
  main (the tables) and its case (one measurement, in its own process).

The command line is taoreg.bench.__main__.
"""
from .common import interleaved_medians, machine, option, run_case, table
from .meshes import CACHE, box_mesh_cached

__all__ = ["CACHE", "box_mesh_cached", "interleaved_medians", "machine", "option", "run_case", "table"]
