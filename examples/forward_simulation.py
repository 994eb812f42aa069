"""A forward simulation: a soft block with a stiffer ball inside, pushed from within.

The block (region 1, 60 mm, E = 5 kPa) holds a ball (region 2, radius 12 mm) whose E is
5 or 50 kPa; the block's outer faces are held, and 200 mN in all push the ball's nodes
along +z (LPS: superior).  The stiffer ball moves less and deforms less: the example prints
its largest displacement for both, and writes the softer case's displacement to an XDMF
file that ParaView or meshio opens.

    python examples/forward_simulation.py [OUTPUT_FOLDER]        # default out/examples

Units are mm, kPa and mN (1 kPa on 1 mm² is 1 mN).  Collective: it runs as it is under
`mpirun -n 2`; the mesh is made, and the results printed, on rank 0.
"""
import os
import sys

import gmsh
import meshio
import numpy as np

import taoreg


def block_with_ball(size_mm=60.0, radius_mm=12.0, h_mm=4.0):
    """A gmsh mesh of the block (region 1) and the ball (region 2) as a TetMesh."""
    gmsh.initialize(readConfigFiles=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.option.setNumber("Mesh.MeshSizeMax", h_mm)
        box = gmsh.model.occ.addBox(0, 0, 0, size_mm, size_mm, size_mm)
        ball = gmsh.model.occ.addSphere(size_mm / 2, size_mm / 2, size_mm / 2, radius_mm)
        _, pieces = gmsh.model.occ.fragment([(3, box)], [(3, ball)])  # the box's pieces, the ball's
        ball = pieces[1][0][1]
        block = next(tag for _, tag in pieces[0] if tag != ball)
        gmsh.model.occ.synchronize()
        gmsh.model.mesh.generate(3)
        tags, xyz, _ = gmsh.model.mesh.getNodes()
        index = np.zeros(int(tags.max()) + 1, dtype=np.int64)
        index[tags.astype(np.int64)] = np.arange(len(tags))
        tets, regions = [], []
        for region, volume in ((1, block), (2, ball)):
            _, _, nodes = gmsh.model.mesh.getElements(3, volume)
            cells = index[np.asarray(nodes[0], dtype=np.int64)].reshape(-1, 4)
            tets.append(cells)
            regions.append(np.full(len(cells), region))
    finally:
        gmsh.finalize()
    return taoreg.make_mesh(xyz.reshape(-1, 3), np.vstack(tets), np.concatenate(regions), source="block")


def main(out="out/examples"):
    from petsc4py import PETSc

    rank = PETSc.COMM_WORLD.getRank()
    mesh = block_with_ball() if rank == 0 else None
    forces = None
    if rank == 0:
        ball = np.unique(mesh.tets[mesh.regions == 2])
        forces = np.zeros((len(mesh.points), 3))
        forces[ball, 2] = 200.0 / len(ball)  # mN
    largest = {}
    for E_ball in (5.0, 50.0):
        sim = taoreg.simulate(mesh, forces, E0={None: 5.0, 2: E_ball}, fix_outer_boundary=True)
        if rank == 0:
            largest[E_ball] = float(np.linalg.norm(sim.displacement, axis=1).max())
            if E_ball == 5.0:
                os.makedirs(out, exist_ok=True)
                meshio.write(os.path.join(out, "forward_example.xdmf"),
                             meshio.Mesh(mesh.points, [("tetra", mesh.tets)], point_data={"u": sim.displacement},
                                         cell_data={"region": [mesh.regions]}))
    if rank == 0:
        for E_ball, u in largest.items():
            print(f"E ball {E_ball:4.0f} kPa: largest displacement {u:.3f} mm")
    return largest


if __name__ == "__main__":
    main(*sys.argv[1:2])
