"""One forward simulation of a mesh: simulate() solves the model of ModelSettings once under
given nodal forces (and, optionally, displacements prescribed at some nodes), and its
Simulation writes forward.h5, forward.xdmf and summary.json.

Units: mm, kPa, mN.  The mesh, the forces, the prescribed displacements and the results'
arrays are on rank 0; simulate() and Simulation.write() are collective.
"""
import time
from dataclasses import dataclass, field, replace

import numpy as np

from .. import output
from ..labels import region_values
from ..errors import InputError
from ..parallel import on_root, world
from .forward import ModelSettings
from .model import make_model


@dataclass
class Simulation:
    """A forward simulation K(E) u = F of a mesh.

    displacement (n, 3, mm) and forces (n, 3, mN) at the nodes of the mesh as read, E_cells
    per tetrahedron: on rank 0 (None on the other ranks); E and poisson {label: value}, the
    solver's iterations, the times (s) of the set-up and the solve, and the numbers of fixed
    and of prescribed nodes: on every rank.
    """

    mesh: object
    E: dict
    poisson: dict
    displacement: np.ndarray
    forces: np.ndarray
    E_cells: np.ndarray
    iterations: int
    setup_s: float
    solve_s: float
    fixed_nodes: int = 0
    comm: object = field(repr=False, default=None)
    prescribed_nodes: int = 0

    def summary(self):
        """What summary.json holds (rank 0)."""
        mesh = self.mesh
        held = {"prescribed_nodes": self.prescribed_nodes} if self.prescribed_nodes else {}
        return {
            "mode": "forward", "mesh": mesh.source, "nodes": len(mesh.points),
            "tetrahedra": len(mesh.tets), "ranks": self.comm.size,
            "E": {str(l): e for l, e in self.E.items()}, "poisson": {str(l): v for l, v in self.poisson.items()},
            "max_displacement_mm": float(np.max(np.linalg.norm(self.displacement, axis=1))),
            "solver_iterations": self.iterations, "time_setup_s": self.setup_s, "time_solve_s": self.solve_s,
            **held,
        }

    def write(self, folder, console=None, provenance=None):
        """forward.h5, forward.xdmf (ParaView), taoreg.log (console(), the run's console so
        far, if given) and summary.json into folder, staged; provenance: what the run records
        of itself (taoreg.output.Provenance; default: the version).  Collective: rank 0 writes;
        an error there is raised on every rank."""
        return on_root(self.comm, self._write, folder, console, provenance)

    def _write(self, folder, console, provenance):
        mesh = self.mesh
        with output.Staging(folder) as st:
            output.write_result(st.path("forward.h5"), st.path("forward.xdmf"), mesh.points, mesh.tets,
                                point_data={"displacement": self.displacement, "force": self.forces},
                                cell_data={"region": mesh.regions, "E": self.E_cells})
            summary = self.summary()
            provenance = provenance or output.library_provenance()
            provenance.write_into(st, summary, console)
            summary["files"] = provenance.manifest(st)
            output.write_json(st.path("summary.json"), summary)


def simulate(mesh, forces, settings=None, *, comm=None, prescribed=None, **changes):
    """Solve K(E) u = F once (or the neo-Hookean equilibrium, settings.material): E from
    settings.E0, the supports from settings.fixed_labels and fix_outer_boundary (a model
    that nothing holds in place is refused, as is a label of the settings that is no region
    of the mesh).

    Collective.  mesh: TetMesh and forces: (n, 3) nodal forces (mN) in its node order, both
    on rank 0; settings: ModelSettings, with `changes` applied by name.  prescribed: (nodes,
    values) on rank 0 (None: none), displacements imposed exactly: node indices (k,) into
    the mesh as read and their displacements (k, 3) mm (the linear material only; the
    lifting is PETSc's MatZeroRowsColumns, the solver the -elast_ one).  They hold the model
    in place as fixed nodes do, and may not be fixed nodes.  Returns a Simulation.
    """
    t0 = time.perf_counter()
    settings = replace(settings or ModelSettings(), **changes)
    comm = world() if comm is None else comm
    imposed = comm.bcast(prescribed is not None, root=0)
    if imposed and settings.material != "linear":
        raise InputError("`prescribed` displacements need the linear material", collective=True)
    on_root(comm, lambda: settings.check_regions(mesh.labels, mesh.source))
    fixed, held, D = on_root(comm, supports, mesh, settings, prescribed) or (None, None, None)
    model = make_model(comm, mesh, fixed, settings)
    try:
        E = region_values(model.labels, settings.E0, "E0", 0.0)
        setup_s = time.perf_counter() - t0
        model.set_E(E)
        f, u = model.vec(), model.vec()
        model.scatter_nodal(forces, out=f)
        t1 = time.perf_counter()
        its, n_held = solve_imposed(model, held, D, f, u) if imposed else (model.solve(f, u), 0)
        solve_s = time.perf_counter() - t1
        U = model.gather_nodal(u)
        E_cells = model.gather_cells(E[np.searchsorted(model.labels, model.lm.regions)])
    finally:
        model.destroy()
    labels = [int(l) for l in model.labels]
    return Simulation(mesh, dict(zip(labels, map(float, E))), dict(zip(labels, map(float, model.poisson))), U,
                      forces, E_cells, its, setup_s, solve_s, int(model.fixed.sum()), comm, n_held)


def supports(mesh, settings, prescribed):
    """Rank 0: the fixed nodes (bool per node), and the prescribed ones (bool per node, or
    None) with their displacements ((n, 3) mm, or None)."""
    from . import boundary

    held, D = boundary.prescribed_nodes(mesh, prescribed) if prescribed is not None else (None, None)
    fixed = boundary.fixed_nodes(mesh, settings.fixed_labels, settings.fix_outer_boundary, held)
    if held is not None and np.any(fixed & held):
        raise InputError(f"`prescribed`: {int(np.sum(fixed & held))} prescribed node(s) are also fixed")
    return fixed, held, D


def solve_imposed(model, held, D, f, u):
    """Collective: u := the solution of K u = f with u = D at the nodes `held` (rank 0: bool
    per node and (n, 3) in the mesh's order); its iterations and the number of those nodes."""
    comm = model.comm
    nodes = comm.bcast(model.lm.to_new(held) if comm.rank == 0 else None, root=0)
    d = model.scatter_nodal(D)
    try:
        model.solve_prescribed(nodes, d, f, u, prefix="elast_").destroy()
    finally:
        d.destroy()
    return model.prescribed_iterations, int(nodes.sum())
