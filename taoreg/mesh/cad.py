"""Meshing CAD-defined shapes with gmsh, into a TetMesh (regions = gmsh physical volumes)."""
import contextlib

import numpy as np

from .tetmesh import make_mesh


@contextlib.contextmanager
def session(name="taoreg"):
    """A quiet, single-threaded, deterministic gmsh session."""
    import gmsh

    gmsh.initialize(readConfigFiles=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.option.setNumber("General.NumThreads", 1)
        gmsh.option.setNumber("Mesh.RandomSeed", 1)
        gmsh.model.add(name)
        yield gmsh
    finally:
        gmsh.finalize()


def tetmesh(gmsh, source="gmsh"):
    """The current gmsh model's tetrahedra, with the physical volume tag of each as its region."""
    tags, xyz, _ = gmsh.model.mesh.getNodes()
    points = xyz.reshape(-1, 3)
    index = np.zeros(int(tags.max()) + 1, dtype=np.int64)
    index[tags.astype(np.int64)] = np.arange(len(tags))
    tets, regions = [], []
    for dim, ptag in gmsh.model.getPhysicalGroups(3):
        for ent in gmsh.model.getEntitiesForPhysicalGroup(dim, ptag):
            types, _, nodes = gmsh.model.mesh.getElements(3, ent)
            for t, n in zip(types, nodes):
                if t == 4:  # 4-node tetrahedron
                    conn = index[n.astype(np.int64)].reshape(-1, 4)
                    tets.append(conn)
                    regions.append(np.full(len(conn), ptag, dtype=np.int32))
    return make_mesh(points, np.concatenate(tets), np.concatenate(regions), source=source)


def mesh_volumes(gmsh, size, order_optimize=True):
    gmsh.option.setNumber("Mesh.MeshSizeMax", size)
    gmsh.option.setNumber("Mesh.MeshSizeMin", size / 4.0)
    gmsh.option.setNumber("Mesh.Optimize", 1 if order_optimize else 0)
    gmsh.model.mesh.generate(3)


def hollow_sphere(a, b, size):
    """Shell a < r < b (region 1), centred at the origin."""
    with session("hollow_sphere") as g:
        outer = g.model.occ.addSphere(0, 0, 0, b)
        inner = g.model.occ.addSphere(0, 0, 0, a)
        shell, _ = g.model.occ.cut([(3, outer)], [(3, inner)])
        g.model.occ.synchronize()
        g.model.addPhysicalGroup(3, [t for _, t in shell], 1)
        mesh_volumes(g, size)
        return tetmesh(g, source="hollow_sphere")


def box_with_inclusion(size=10.0, radius=3.0, h=1.5, path=None):
    """A cube [0, size]^3 (region 1) with a conforming spherical inclusion at its centre (region 2)."""
    with session("box_with_inclusion") as g:
        box = g.model.occ.addBox(0, 0, 0, size, size, size)
        ball = g.model.occ.addSphere(size / 2, size / 2, size / 2, radius)
        out, _ = g.model.occ.fragment([(3, box)], [(3, ball)])
        g.model.occ.synchronize()
        vols = [t for d, t in out if d == 3]
        # the inclusion is the smaller of the two volumes
        masses = [g.model.occ.getMass(3, t) for t in vols]
        inc = vols[int(np.argmin(masses))]
        g.model.addPhysicalGroup(3, [t for t in vols if t != inc], 1)
        g.model.addPhysicalGroup(3, [inc], 2)
        mesh_volumes(g, h)
        if path:
            g.option.setNumber("Mesh.MshFileVersion", 4.1)
            g.write(path)
        return tetmesh(g, source=path or "box_with_inclusion")
