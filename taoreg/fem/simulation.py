"""One forward simulation of a mesh: simulate() solves the model of ModelSettings once under
given nodal forces, and its Simulation writes forward.h5, forward.xdmf and summary.json.

Units: mm, kPa, mN.  The mesh, the forces and the results' arrays are on rank 0;
simulate() and Simulation.write() are collective.
"""
import time
from dataclasses import dataclass, field, replace

import numpy as np

from .. import output
from ..labels import region_values
from ..parallel import on_root, world
from .forward import ModelSettings
from .model import make_model


@dataclass
class Simulation:
    """A forward simulation K(E) u = F of a mesh.

    displacement (n, 3, mm) and forces (n, 3, mN) at the nodes of the mesh as read, E_cells
    per tetrahedron: on rank 0 (None on the other ranks); E and poisson {label: value}, the
    solver's iterations, the times (s) of the set-up and the solve, and the number of fixed
    nodes: on every rank.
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

    def summary(self):
        """What summary.json holds (rank 0)."""
        mesh = self.mesh
        return {
            "mode": "forward", "mesh": mesh.source, "nodes": len(mesh.points),
            "tetrahedra": len(mesh.tets), "ranks": self.comm.size,
            "E": {str(l): e for l, e in self.E.items()}, "poisson": {str(l): v for l, v in self.poisson.items()},
            "max_displacement_mm": float(np.max(np.linalg.norm(self.displacement, axis=1))),
            "solver_iterations": self.iterations, "time_setup_s": self.setup_s, "time_solve_s": self.solve_s,
        }

    def write(self, folder, console=None):
        """forward.h5, forward.xdmf (ParaView), taoreg.log (console(), the run's console so
        far, if given) and summary.json into folder, staged.  Collective: rank 0 writes; an
        error there is raised on every rank."""
        return on_root(self.comm, self._write, folder, console)

    def _write(self, folder, console):
        mesh = self.mesh
        with output.Staging(folder) as st:
            output.write_result(st.path("forward.h5"), st.path("forward.xdmf"), mesh.points, mesh.tets,
                                point_data={"displacement": self.displacement, "force": self.forces},
                                cell_data={"region": mesh.regions, "E": self.E_cells})
            output.write_log(st, console)
            output.write_json(st.path("summary.json"), self.summary())


def simulate(mesh, forces, settings=None, *, comm=None, **changes):
    """Solve K(E) u = F once (or the neo-Hookean equilibrium, settings.material): E from settings.E0, the supports from settings.fixed_labels and
    fix_outer_boundary (a model that nothing holds in place is refused, as is a label of the
    settings that is no region of the mesh).

    Collective.  mesh: TetMesh and forces: (n, 3) nodal forces (mN) in its node order, both
    on rank 0; settings: ModelSettings, with `changes` applied by name.  Returns a Simulation.
    """
    from . import boundary

    t0 = time.perf_counter()
    settings = replace(settings or ModelSettings(), **changes)
    comm = world() if comm is None else comm
    on_root(comm, lambda: settings.check_regions(mesh.labels, mesh.source))
    fixed = on_root(comm, boundary.fixed_nodes, mesh, settings.fixed_labels, settings.fix_outer_boundary)
    model = make_model(comm, mesh, fixed, settings)
    try:
        E = region_values(model.labels, settings.E0, "E0", 0.0)
        setup_s = time.perf_counter() - t0
        model.set_E(E)
        f, u = model.vec(), model.vec()
        model.scatter_nodal(forces, out=f)
        t1 = time.perf_counter()
        its = model.solve(f, u)
        solve_s = time.perf_counter() - t1
        U = model.gather_nodal(u)
        E_cells = model.gather_cells(E[np.searchsorted(model.labels, model.lm.regions)])
    finally:
        model.destroy()
    labels = [int(l) for l in model.labels]
    return Simulation(mesh, dict(zip(labels, map(float, E))), dict(zip(labels, map(float, model.poisson))), U,
                      forces, E_cells, its, setup_s, solve_s, int(model.fixed.sum()), comm)
