"""A mesh registration: the block with a ball of forward_simulation.py, registered to an egg.

The reference surface is an ellipsoid, the ball stretched by 10% along z and moved 1 mm
along +x, written as STL (marching cubes of its implicit function, as a surface from a
segmentation would be).  taoreg estimates a pressure on the ball's wall and the ball's E
relative to the block's (the block's E stays at E0 and fixes the scale), with the block's
outer faces held, so that the ball's surface lands on the egg.  It prints the RMS
distance from the ball's surface to the egg before and after, and E with its standard
deviation.  The ball carries the only load, on its own wall, so its E is poorly determined
(a stiffer ball under a larger pressure takes the same shape): with a load on a neighbour
instead, a passive organ's E is identifiable (the README's "What the method estimates").

    python examples/mesh_registration.py [OUTPUT_FOLDER]        # default out/examples

The same run on the command line: `python -m taoreg -taoreg_moving_mesh block.msh
-taoreg_reference_surfaces 2:egg.stl -taoreg_fix_outer_boundary -taoreg_output ...`.
Collective; the inputs are made on rank 0.
"""
import os
import sys

import meshio
import numpy as np
from skimage import measure

import taoreg
from forward_simulation import block_with_ball


def egg_stl(path, center=(31.0, 30.0, 30.0), radii=(12.0, 12.0, 13.2), voxel=0.5):
    """The ellipsoid's surface, by marching cubes at `voxel` mm, written to `path` (STL, mm)."""
    axes = [np.arange(c - r - 2, c + r + 2, voxel) for c, r in zip(center, radii)]
    X, Y, Z = np.meshgrid(*axes, indexing="ij")
    level = ((X - center[0]) / radii[0]) ** 2 + ((Y - center[1]) / radii[1]) ** 2 + ((Z - center[2]) / radii[2]) ** 2
    verts, faces, _, _ = measure.marching_cubes(level, 1.0, spacing=(voxel,) * 3, allow_degenerate=False)
    verts += [a[0] for a in axes]
    meshio.write(path, meshio.Mesh(verts, [("triangle", faces)]))
    return path


def main(out="out/examples"):
    from petsc4py import PETSc

    rank = PETSc.COMM_WORLD.getRank()
    os.makedirs(out, exist_ok=True)
    egg = os.path.join(out, "egg.stl")
    mesh = None
    if rank == 0:
        egg_stl(egg)
        mesh = block_with_ball(h_mm=5.0)
    PETSc.COMM_WORLD.barrier()
    result = taoreg.register(mesh, {2: egg}, tissue_label=1, fix_outer_boundary=True, alternate_cycles=6,
                             label_names={1: "block", 2: "ball"}, log=lambda line: None)
    before, after = result.summary["surface_rms_before_mm"]["2"], result.summary["surface_rms_mm"]["2"]
    if rank == 0:
        print(f"ball: RMS distance to the egg {before:.2f} -> {after:.2f} mm; "
              f"E ball {result.E[2]:.1f} ± {result.E_sd[2]:.1f} kPa, E block {result.E[1]:.1f} kPa (E0)")
    return result


if __name__ == "__main__":
    main(*sys.argv[1:2])
