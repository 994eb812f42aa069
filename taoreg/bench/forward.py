"""Forward-model benchmark: element kernel, re-assembly for a new E, solves, memory, ranks.

python -m taoreg.bench forward -bench_sizes 10000,100000,1000000 -bench_ranks 1,2
"""
import sys
import time

import numpy as np

from ..parallel import peak_rss_mb
from .common import option, run_case, table
from .meshes import box_mesh_cached

# The -bench_ options of this benchmark: name, default, help (python -m taoreg.bench -help lists them).
OPTIONS = (
    ("sizes", "10000,100000,1000000", "mesh sizes (tetrahedra) of the box meshes"),
    ("ranks", "1,2", "rank counts to run each size on"),
    ("solvers", "gamg,mumps,cholmod", "solver configurations compared"),
)


SOLVERS = {
    "gamg": dict(ksp_type="cg", pc_type="gamg"),
    "mumps": dict(ksp_type="preonly", pc_type="cholesky", pc_factor_mat_solver_type="mumps"),
    "cholmod": dict(ksp_type="preonly", pc_type="cholesky", pc_factor_mat_solver_type="cholmod"),
}


def case(n_tets, solvers):
    """One process (or one mpirun job): measure everything for one mesh size."""
    import petsc4py

    petsc4py.init(sys.argv[:1])
    from ..fem.forward import ForwardModel
    from ..parallel import world

    comm = world()
    mesh, fixed, F = box_problem(comm, n_tets)
    comm.Barrier()
    t0 = time.perf_counter()
    model = ForwardModel(comm, mesh, fixed, {None: 0.45})
    t_setup = time.perf_counter() - t0

    lm = model.lm
    t_kernel = time_kernel(comm, lm)
    t_first_assembly, t_reassembly = time_assembly(comm, model)
    f = model.scatter_nodal(F)
    u = model.vec()
    model.zero_fixed(f)
    result = dict(n_tets=lm.n_elements, n_dofs=3 * lm.n_nodes, ranks=comm.size, setup_s=t_setup,
                  kernel_s=t_kernel, first_assembly_s=t_first_assembly, reassembly_first_s=t_reassembly[0],
                  reassembly_s=t_reassembly[1],
                  solvers={})
    time_solvers(comm, model, f, u, solvers, result["solvers"])
    result["peak_mb"] = comm.allreduce(peak_rss_mb(), op=_sum())
    if comm.rank == 0:
        import json

        print(json.dumps(result), flush=True)


def box_problem(comm, n_tets):
    """The box mesh (rank 0; None elsewhere), its fixed nodes (the face z = 0) and its nodal
    forces (0.1 mN along x on each node of the face z = 100 mm)."""
    mesh = box_mesh_cached(n_tets) if comm.rank == 0 else None
    fixed = F = None
    if comm.rank == 0:
        fixed = mesh.points[:, 2] < 1e-9
        F = np.zeros_like(mesh.points)
        F[mesh.points[:, 2] > 100 - 1e-9, 0] = 0.1
    return mesh, fixed, F


def time_kernel(comm, lm):
    """Seconds (the slowest rank's) of the element kernel over the local elements, in chunks."""
    from ..fem.element import lame
    from ..fem.stiffness import CHUNK, element_blocks

    lam, mu = lame(1.0, np.full(min(CHUNK, len(lm.tets)), 0.45))
    comm.Barrier()
    t0 = time.perf_counter()
    for s in range(0, len(lm.tets), CHUNK):
        X = lm.coords[lm.tets[s:s + CHUNK]]
        element_blocks(X, lam[:len(X)], mu[:len(X)])
    return comm.allreduce(time.perf_counter() - t0, op=_max())


def time_assembly(comm, model):
    """Seconds of the first assembly of K (rank 0's), and of the two re-assemblies for a new E
    that follow (the slowest rank's)."""
    comm.Barrier()
    t0 = time.perf_counter()
    model.set_E([10.0, 30.0])
    t_first_assembly = time.perf_counter() - t0
    # the first change of a region's E also keeps its positions in K for the next ones
    # (stiffness.py): the first and a following new E are timed apart
    t_reassembly = []
    for E in ([12.0, 30.0], [14.0, 30.0]):
        comm.Barrier()
        t0 = time.perf_counter()
        model.set_E(E)
        t_reassembly.append(comm.allreduce(time.perf_counter() - t0, op=_max()))
    return t_first_assembly, t_reassembly


def time_solvers(comm, model, f, u, solvers, out):
    """Each solver configuration's first and repeated solve of K u = f (seconds, iterations,
    the peak RSS of all ranks so far), into out[name]; CHOLMOD on one rank only."""
    from petsc4py import PETSc

    from ..fem.solver import ElasticSolver

    db = PETSc.Options()
    for name in solvers:
        if name == "cholmod" and comm.size > 1:
            continue  # CHOLMOD is serial only
        prefix = f"bench_{name}_"
        for k, v in SOLVERS[name].items():
            db.setValue(prefix + k, v)
        solver = ElasticSolver(model.K, model.lm.owned_coords, prefix)
        times, its = [], []
        for _ in range(2):  # first solve (with preconditioner set-up), then a repeated one
            u.set(0.0)
            comm.Barrier()
            t0 = time.perf_counter()
            its.append(solver.solve(f, u))
            times.append(time.perf_counter() - t0)
        solver.destroy()
        out[name] = dict(first_s=times[0], repeat_s=times[1], its=its[1],
                         peak_mb=comm.allreduce(peak_rss_mb(), op=_sum()))


def _max():
    from mpi4py import MPI

    return MPI.MAX


def _sum():
    from mpi4py import MPI

    return MPI.SUM


def main(opts):
    sizes = [int(float(s)) for s in option(opts, OPTIONS, "sizes").split(",")]
    ranks = [int(r) for r in option(opts, OPTIONS, "ranks").split(",")]
    solvers = option(opts, OPTIONS, "solvers").split(",")
    for n in sizes:  # mesh once, outside the timed cases
        box_mesh_cached(n, log=lambda s: print(s, file=sys.stderr, flush=True))
    results = []
    for n in sizes:
        for r in ranks:
            print(f"forward: {n} tetrahedra on {r} rank(s) ...", file=sys.stderr, flush=True)
            results.append(run_case("taoreg.bench.forward", ["case", n, ",".join(solvers)], ranks=r))
    rows = []
    for res in results:
        g = res["solvers"].get("gamg", {})
        rows.append([
            f"{res['n_tets']:,}", f"{res['n_dofs']:,}", res["ranks"],
            f"{res['n_tets'] / res['kernel_s']:.3g}",  # all ranks together
            f"{res['setup_s']:.2f}", f"{res['reassembly_first_s']:.3f}", f"{res['reassembly_s']:.3f}",
            f"{res['reassembly_s'] / g['repeat_s'] * 100:.1f}%" if g else "-",
            f"{g['peak_mb']:.0f}" if g else "-",
            f"{g['peak_mb'] / res['n_tets'] * 1e6 / 1024:.2f}" if g else "-"])
    out = ["### Forward model: set-up, element kernel, re-assembly for a new E", "",
           table(["tets", "dofs", "ranks", "kernel (tets/s)", "set-up (s)", "first new E (s)",
                  "re-assembly, next new E (s)", "next new E / GAMG solve", "peak RSS with GAMG, all ranks (MB)",
                  "GB per M tets (GAMG)"], rows), ""]
    rows = []
    for res in results:
        for name, s in res["solvers"].items():
            rows.append([f"{res['n_tets']:,}", res["ranks"], name, f"{s['first_s']:.2f}",
                         f"{s['repeat_s']:.2f}", s["its"], f"{s['peak_mb']:.0f}"])
    out += ["### Forward model: one solve K u = F (first: with preconditioner or factorization)", "",
            table(["tets", "ranks", "solver", "first solve (s)", "repeated solve (s)", "iterations",
                   "peak RSS so far (MB)"], rows)]
    return "\n".join(out)


if __name__ == "__main__":
    if len(sys.argv) >= 3 and sys.argv[1] == "case":
        case(int(sys.argv[2]), sys.argv[3].split(",") if len(sys.argv) > 3 else list(SOLVERS))
