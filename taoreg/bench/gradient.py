"""Gradient benchmark: one objective+gradient evaluation in units of one forward solve, and the
adjoint gradient against the seed's Jacobian-column gradient (one solve per parameter).

python -m taoreg.bench gradient [-bench_gradient_h 3.5,2.1] [-bench_gradient_solvers default,direct,gamg]
    [-bench_jacobian_budget 120]
A Jacobian gradient that would take longer than -bench_jacobian_budget seconds is
extrapolated from the measured time of one solve (and marked so).
"""
import sys
import time

import numpy as np

from .common import interleaved_medians, option, run_case, table


# The -bench_ options of this benchmark: name, default, help (python -m taoreg.bench -help lists them).
OPTIONS = (
    ("gradient_h", "4", "element sizes (mm) of the phantom meshes"),
    ("gradient_params", "100,1000,10000", "numbers of load parameters"),
    ("jacobian_budget", "120", "seconds beyond which the Jacobian-column gradient is extrapolated"),
    ("gradient_solvers", "default", "solver options: default, direct, gamg"),
)


def case(h, counts, jacobian_max, solver="default"):
    """One process: the phantom's registration problem at element size h (mm) with the solver
    option `solver`, one forward solve timed, then a row per number of load parameters in
    counts (params_row); prints the JSON of the measurements on rank 0."""
    import petsc4py

    petsc4py.init(sys.argv[:1])
    choose_solver(solver)
    from ..parallel import world

    comm = world()
    s = phantom_problem(comm, h)
    model, p0 = s.model, s.params
    f, u = model.vec(), model.vec()
    p0.force_vector(s.x0, f)
    model.set_E(p0.E(s.x0))
    model.solve(f, u)  # preconditioner or factorization set up

    def cold_solve():  # from a zero initial guess: the warm start must not make it look free
        u.set(0.0)
        model.solve(f, u)

    t_solve, = interleaved_medians([cold_solve])
    all_nodes = np.flatnonzero(s.force_mask)
    rows = [params_row(comm, s, all_nodes, n_params, cold_solve, t_solve, jacobian_max) for n_params in counts]
    if comm.rank == 0:
        import json

        print(json.dumps(dict(n_tets=model.lm.n_elements, ranks=comm.size, solve_s=t_solve, solver=solver,
                              ksp=model.solver.ksp.getType(), pc=model.solver.ksp.getPC().getType(),
                              n_force_nodes=len(all_nodes), rows=rows)), flush=True)


def choose_solver(solver):
    """The PETSc options of the forward and prescribed solves for the solver option `solver`
    (gamg, direct; default: taoreg's own choice, nothing set)."""
    chosen = {"gamg": dict(ksp_type="cg", pc_type="gamg"),
              # a factorization also above the default's -taoreg_direct_max_tets
              "direct": dict(ksp_type="preonly", pc_type="cholesky", pc_factor_mat_solver_type="cholmod")}
    if solver in chosen:
        from petsc4py import PETSc

        for prefix in ("elast_", "prescribed_"):
            for k, v in chosen[solver].items():
                PETSc.Options().setValue(prefix + k, v)


def phantom_problem(comm, h):
    """The registration set-up (taoreg.inverse.setup.build) of the phantom meshed at h (mm)
    towards its own surfaces deformed by a truth simulation: bone fixed, outer boundary fixed."""
    from .. import phantom as P
    from ..inverse import surfaces
    from ..inverse.setup import build
    from ..inverse.settings import RegistrationSettings

    mesh = P.pelvis_mesh(h) if comm.rank == 0 else None
    E = {P.TISSUE: 10.0, P.PROSTATE: 30.0, P.BLADDER: 5.0, P.RECTUM: 5.0, P.BONE: 1e3}
    U = P.simulate(comm, mesh, E, {P.BLADDER: 20.0, P.RECTUM: 15.0})
    ref = None
    if comm.rank == 0:
        moved = P.deformed(mesh, U)
        ref = {l: surfaces.boundary_surface(moved, l) for l in (P.PROSTATE, P.BLADDER, P.RECTUM)}
    settings = RegistrationSettings().replace(fixed_labels=(P.BONE,), fix_outer_boundary=True)
    return build(comm, settings, mesh, ref)


def params_row(comm, s, all_nodes, n_params, cold_solve, t_solve, jacobian_max):
    """The measurements with about n_params parameters (the E's and 3 per force node, the
    nodes a spread-out subset of all_nodes): the adjoint evaluation, its forward solve alone
    and the bare solve cold_solve, interleaved; the Jacobian-column gradient measured within
    jacobian_max seconds, extrapolated from t_solve beyond."""
    from ..inverse.loads import NodalLoads
    from ..inverse.parameters import ParameterSpace
    from ..inverse.problem import RegistrationProblem

    model, p0 = s.model, s.params
    k = max(1, min(len(all_nodes), (n_params - p0.n_E) // 3))
    # a spread-out subset of the force nodes, the same on every rank
    nodes = all_nodes[np.linspace(0, len(all_nodes) - 1, k).round().astype(int)]
    p = ParameterSpace(model.lm, model.labels, p0.E0, s.roles.estimate, p0.E_min, p0.E_max,
                       NodalLoads(model.lm, np.unique(nodes)), p0.force_scale)
    problem = RegistrationProblem(model, s.misfit, p)
    x, g = p.initial(), p.vec()
    xa = x.getArray()
    xa[p.n_E_local:] = np.random.default_rng(comm.rank).normal(size=len(xa) - p.n_E_local)
    problem.objective_gradient(x, g)

    def cold_evaluation():  # forward and adjoint from zero, as cold_solve
        problem.u.set(0.0)
        problem.lam.set(0.0)
        problem.objective_gradient(x, g)

    def cold_forward():  # the forward solve of the same evaluation alone: the unit of its cost
        problem.u.set(0.0)
        problem.objective(x)

    # with the bare solve of the initial forces in the same rounds, the unit of the earlier tables
    t_adj, t_fwd, t_bare = interleaved_medians([cold_evaluation, cold_forward, cold_solve])
    # the Jacobian route costs one solve per parameter: measured while that stays within
    # the budget (seconds), extrapolated beyond
    measured = p.size * t_solve <= jacobian_max
    if measured:
        problem.gradient_method = "jacobian"
        problem.u.set(0.0)
        t0 = time.perf_counter()
        problem.objective_gradient(x, g)
        t_jac = time.perf_counter() - t0
    else:
        t_jac = t_solve * (p.size + 1)  # one sensitivity solve per parameter, plus the forward
    out = dict(params=p.size, adjoint_s=t_adj, forward_s=t_fwd, bare_solve_s=t_bare, jacobian_s=t_jac,
               measured=measured)
    p.destroy()
    return out


COLUMNS = """"in forward solves" divides an evaluation's time by the time of its objective alone at the
same x (its forward solve from a zero initial guess and the misfit, with the factor or
preconditioner already built); "in solves with the initial forces" by one bare KSP solve with
the initial guess's forces, a smoother right-hand side.  The evaluation, its objective and the
bare solve are timed in alternation, round by round, for as many rounds as fit in about 10 s
(3 to 15), and the medians are shown.  A Jacobian-column gradient that would take longer than
-bench_jacobian_budget is extrapolated from the time of one solve."""


def main(opts):
    hs = [float(h) for h in option(opts, OPTIONS, "gradient_h").split(",")]
    counts = [int(c) for c in option(opts, OPTIONS, "gradient_params").split(",")]
    jmax = float(option(opts, OPTIONS, "jacobian_budget"))
    solvers = option(opts, OPTIONS, "gradient_solvers").split(",")
    out = [COLUMNS, ""]
    scaling = []
    for solver in solvers:
        for h in hs:
            print(f"gradient: h = {h:g} mm, {solver} solver ...", file=sys.stderr, flush=True)
            res = run_case("taoreg.bench.gradient", ["case", h, ",".join(map(str, counts)), jmax, solver])
            t = res["solve_s"]
            rows = []
            for r in res["rows"]:
                rows.append([f"{r['params']:,}", f"{r['adjoint_s']:.3f}", f"{r['forward_s']:.3f}",
                             f"{r['adjoint_s'] / r['forward_s']:.2f}", f"{r['adjoint_s'] / r['bare_solve_s']:.2f}",
                             f"{r['jacobian_s']:.1f}" + ("" if r["measured"] else " (extrapolated)"),
                             f"{r['jacobian_s'] / r['adjoint_s']:,.0f}x"])
            scaling.append((solver, res["n_tets"], res["rows"][-1]["adjoint_s"], f"{res['ksp']}+{res['pc']}"))
            out += [f"### Gradient: adjoint against the seed's Jacobian columns ({res['n_tets']:,} tets, "
                    f"{res['ranks']} rank(s), {res['ksp']} + {res['pc']}, {res['n_force_nodes']} force nodes "
                    f"available; one forward solve {t:.3f} s)", "",
                    table(["parameters", "adjoint objective+gradient (s)", "its forward solve alone (s)",
                           "in forward solves", "in solves with the initial forces",
                           "Jacobian-column gradient (s)", "Jacobian / adjoint"], rows), ""]
    if len(hs) > 1:
        import math

        rows = []
        for solver in solvers:
            pts = [(n, s, kind) for sv, n, s, kind in scaling if sv == solver]
            for (n0, s0, k0), (n1, s1, k1) in zip(pts, pts[1:]):
                rows.append([solver, f"{n0:,} ({k0})", f"{n1:,} ({k1})", f"{s0:.3f}", f"{s1:.3f}",
                             f"{math.log(s1 / s0) / math.log(n1 / n0):.2f}"])
        out += ["### Time per optimizer iteration (one objective+gradient evaluation) against the mesh size", "",
                table(["solver option", "N0 (tets)", "N1 (tets)", "time at N0 (s)", "time at N1 (s)",
                       "exponent p in time ~ N^p"], rows)]
    return "\n".join(out)


if __name__ == "__main__":
    if len(sys.argv) >= 5 and sys.argv[1] == "case":
        case(float(sys.argv[2]), [int(c) for c in sys.argv[3].split(",")], float(sys.argv[4]),
             sys.argv[5] if len(sys.argv) > 5 else "default")
