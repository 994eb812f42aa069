"""The command line: wires options, input, model and output.  No numerics here."""
import os
import sys
import time
import traceback

import numpy as np
from petsc4py import PETSc

from .. import output
from ..errors import InputError, SolverError, TaoregError
from ..fem import boundary
from ..fem.forward import ForwardModel
from ..labels import label_text, region_values
from ..mesh.io import read_mesh
from ..parallel import on_root, print0, world
from .options import HELP_INTRO, AppOptions, help_table


def main(want_help=False):
    """taoreg's command line: a registration, or one forward simulation (-taoreg_mode)."""
    def dispatch(comm, opts):
        if opts["mode"] == "forward":
            return run_forward(comm, opts)
        res = run_registration(comm, opts)
        # solver trouble: the best result so far is written, but the run did not finish
        return SolverError.exit_status if res is not None and res.summary.get("solver_failure") else 0

    return run_app(dispatch, want_help=want_help)


def run_app(fn, table=None, prefix="taoreg_", intro=HELP_INTRO, want_help=False):
    """Run fn(comm, opts) with the errors a user should see turned into one clear line."""
    comm = world()
    opts = AppOptions(table=table, prefix=prefix)
    try:
        opts.check_known()
        if want_help:
            return print_help(comm, opts, intro)
        return fn(comm, opts) or 0
    except TaoregError as exc:
        if opts.db.hasName(prefix + "debug"):
            traceback.print_exc()
        program = prefix.rstrip("_")
        if exc.collective or comm.size == 1:
            # every rank raises the same error: rank 0 says it once, all exit
            print0(comm, f"{program}: error: {exc}", file=sys.stderr)
            return exc.exit_status
        # met by this rank alone: say it here, and stop the others (they may wait in a collective)
        print(f"{program}: error (rank {comm.rank}): {exc}", file=sys.stderr, flush=True)
        comm.Abort(exc.exit_status)
    except Exception:
        # A bug or a failure on this rank only: say where, and stop every rank (no hang).
        traceback.print_exc()
        sys.stderr.flush()
        if comm.size > 1:
            comm.Abort(1)
        return 1


def print_help(comm, opts, intro):
    print0(comm, help_table(opts.table, opts.prefix, intro))
    print0(comm, "\nPETSc options of the objects created (elasticity solver, partitioner, optimizer):")
    # Creating the objects with -help set makes PETSc list their options.
    PETSc.Options().setValue("help", None)
    ksp = PETSc.KSP().create()
    ksp.setOptionsPrefix("elast_")
    ksp.setType("cg")
    ksp.getPC().setType("gamg")
    ksp.setFromOptions()
    part = PETSc.MatPartitioning().create()
    part.setOptionsPrefix("part_")
    part.setFromOptions()
    tao = PETSc.TAO().create()
    tao.setType(PETSc.TAO.Type.BLMVM)
    tao.setFromOptions()
    for o in (ksp, part, tao):
        o.destroy()
    return 0


def load_mesh(comm, opts):
    """Read the moving mesh on rank 0 (every rank gets the same error if it is bad)."""
    if opts["moving_mesh"] is None:
        raise InputError("no moving anatomy: set -taoreg_moving_labels FILE (a label image) or "
                         "-taoreg_moving_mesh FILE (.msh, .vtu, .xdmf)", collective=True)
    path, key = opts["moving_mesh"], opts["region_key"]
    return on_root(comm, read_mesh, path, key)


def run_registration(comm, opts):
    """Registration of the moving mesh to reference organ surfaces."""
    from ..inverse.register import run_register
    from ..inverse.surfaces import read_surface

    if opts["moving_labels"] is not None:
        from ..imaging.pipeline import run_images

        return run_images(comm, opts)
    mesh = load_mesh(comm, opts)
    files = opts["reference_surfaces"]
    if not files:
        raise InputError("no reference: set -taoreg_reference_surfaces LABEL:FILE,... (closed surfaces)",
                         collective=True)
    reference = on_root(comm, lambda: {int(l): read_surface(p) for l, p in files.items()})
    if comm.rank == 0 and not opts["quiet"]:
        for note in mesh.notes:
            print(f"taoreg: {mesh.source}: {note}", flush=True)
    return run_register(comm, opts, mesh, reference)


def run_forward(comm, opts):
    """Forward simulation: given E and loads, solve K u = F and write the displacement."""
    t0 = time.perf_counter()
    quiet = opts["quiet"]
    mesh = load_mesh(comm, opts)
    fixed_labels, fix_outer = opts["fixed_labels"], opts["fix_outer_boundary"]
    pressure, nodal = opts["pressure"], opts["nodal_forces"]
    E_map, poisson, partition = opts["E0"], opts["poisson"], opts["partition"]
    direct_max = opts["direct_max_tets"]
    folder, names = opts["output"], opts["label_names"]

    def loads():
        if not pressure and nodal is None:
            raise InputError("nothing to simulate: give -taoreg_pressure LABEL:kPa or "
                             "-taoreg_nodal_forces FILE")
        fixed = boundary.fixed_nodes(mesh, fixed_labels, fix_outer)
        f = boundary.pressure_forces(mesh, pressure)
        if nodal is not None:
            f += boundary.read_nodal_forces(nodal, mesh)
        return fixed, f

    fixed, forces = on_root(comm, loads) or (None, None)
    opts.check_used()
    model = ForwardModel(comm, mesh, fixed, poisson, partition, direct_max)
    E = region_values(model.labels, E_map, "E0", 0.0)
    t_setup = time.perf_counter() - t0
    if comm.rank == 0 and not quiet:
        for note in mesh.notes:
            print(f"taoreg: {mesh.source}: {note}")
        regions = ", ".join(label_text(l, names) for l in model.labels)
        print(f"taoreg: {mesh.source}: {len(mesh.points)} nodes, {len(mesh.tets)} tetrahedra, "
              f"regions {regions}; {int(fixed.sum())} fixed nodes; {comm.size} rank(s)", flush=True)

    model.set_E(E)
    f, u = model.vec(), model.vec()
    model.scatter_nodal(forces, out=f)
    t1 = time.perf_counter()
    its = model.solve(f, u)
    t_solve = time.perf_counter() - t1
    U = model.gather_nodal(u)
    E_cells = model.gather_cells(E[np.searchsorted(model.labels, model.lm.regions)])
    if comm.rank == 0:
        umax = float(np.max(np.linalg.norm(U, axis=1)))
        summary = {
            "mode": "forward", "mesh": mesh.source, "nodes": len(mesh.points),
            "tetrahedra": len(mesh.tets), "ranks": comm.size,
            "E": {str(int(l)): float(e) for l, e in zip(model.labels, E)},
            "poisson": {str(int(l)): float(v) for l, v in zip(model.labels, model.poisson)},
            "max_displacement_mm": umax, "solver_iterations": its,
            "time_setup_s": t_setup, "time_solve_s": t_solve,
        }
        with output.Staging(folder) as st:
            output.write_result(st.path("forward.h5"), st.path("forward.xdmf"), mesh.points, mesh.tets,
                                point_data={"displacement": U, "force": forces},
                                cell_data={"region": mesh.regions, "E": E_cells})
            output.write_json(st.path("summary.json"), summary)
        if not quiet:
            print(f"taoreg: solved in {t_solve:.2f} s ({its} iterations); max |u| = {umax:.4g} mm")
            print(f"taoreg: wrote {os.path.join(folder, 'forward.xdmf')} (+ .h5) and "
                  f"{os.path.join(folder, 'summary.json')}", flush=True)
    comm.Barrier()
    model.destroy()
