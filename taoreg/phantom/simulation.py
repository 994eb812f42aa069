"""The phantom's truth simulation: the forward model on the phantom's mesh, pressure on the
walls of the loaded organs, the bone fixed, and optionally more nodal forces and
prescribed displacements (simulate, collective), and the mesh deformed by its displacement
(deformed).  mm, kPa, mN; the displacement runs from the undeformed (moving) anatomy to the
deformed (reference) one.
"""
from .anatomy import BONE, PROSTATE, TISSUE


def simulate(comm, mesh, E, pressures, fixed_labels=(BONE,), fix_outer_boundary=True, poisson=0.45,
             against=(TISSUE,), passive=(PROSTATE,), profile=None, material="linear", forces=None,
             prescribed=None):
    """Collective forward simulation of the phantom: displacement (n, 3) on rank 0 (None elsewhere).

    mesh on rank 0; E: {label: kPa}; poisson: one ratio or a labelmap; pressures: {label: kPa}
    on the walls of those organs that face the regions `against` (default: the tissue),
    varying over a wall as profile(label, points) says (default: uniform); no force acts on
    the surface nodes of the `passive` organs (default: the prostate), also where they touch
    a loaded organ.  material: the model's (taoreg.fem.forward.MATERIALS; "neohookean":
    finite strain, the dead loads reached by continuation).  forces: more nodal forces (n, 3)
    mN, added to the walls' (also on passive organs: a body force); prescribed: (nodes,
    values), displacements (mm) imposed at those nodes (fem.simulation.simulate); both on
    rank 0, None: none.
    """
    from ..fem import boundary
    from ..fem.forward import ModelSettings
    from ..fem.simulation import simulate as solve
    from ..inverse.surfaces import organ_surface_nodes
    from ..parallel import on_root

    def loads():
        F = boundary.pressure_forces(mesh, pressures, against, profile)
        for label in passive:
            F[organ_surface_nodes(mesh, label)[0]] = 0.0
        return F if forces is None else F + forces

    poisson = dict(poisson) if isinstance(poisson, dict) else {None: poisson}
    settings = ModelSettings(E0=E, poisson=poisson, fixed_labels=fixed_labels,
                             fix_outer_boundary=fix_outer_boundary, material=material)
    return solve(mesh, on_root(comm, loads), settings, comm=comm, prescribed=prescribed).displacement


def deformed(mesh, U):
    """The mesh with its nodes moved by U."""
    from ..mesh.tetmesh import TetMesh

    return TetMesh(mesh.points + U, mesh.tets, mesh.regions, mesh.node_ids, source=f"{mesh.source} deformed")
