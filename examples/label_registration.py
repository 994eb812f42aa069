"""A label-image registration through the Python API: a filling "bladder" pushes an organ.

Two label images of 60 x 60 x 50 voxels of 1.5 mm are made with SimpleITK: tissue (1), an
ellipsoidal organ (2) and a ball above it (3).  In the reference image the ball is larger
(it has filled) and the organ below is pushed down and flattened.  `taoreg.register`
meshes the moving labels and estimates a pressure on the ball's wall (`force_labels`: the
organ that pushes) and the passive organ's E (`estimate_labels`; the tissue's and the ball's
stay at E0: a pressure on the ball's own wall can be traded for its stiffness, so its E is
not determined by the shapes); the image's outer faces are held (`fix_outer_boundary`:
there is no bone here).  Then
`write` writes what the command line writes (the ITK displacement field, the warped labels,
summary.json, report.png, ...).  The example prints each organ's Dice before and after and
the estimated E with its standard deviation.

    python examples/label_registration.py [OUTPUT_FOLDER]        # default out/examples

Coordinates are ITK's physical ones (LPS mm); the images' origin and spacing are kept
through the whole chain.  Collective: the same script runs under `mpirun -n 2`.
"""
import os
import sys

import numpy as np
import SimpleITK as sitk

import taoreg

SHAPE = (60, 60, 50)  # x, y, z voxels
SPACING = 1.5  # mm


def labels(ball_radius, organ_center_z, organ_radii):
    """Tissue 1 everywhere, the organ 2 (an ellipsoid) and the ball 3 above it, as an image."""
    x, y, z = np.meshgrid(*[(np.arange(n) + 0.5) * SPACING for n in SHAPE], indexing="ij")
    lab = np.ones(SHAPE, np.uint8)
    organ = ((x - 45.0) / organ_radii[0]) ** 2 + ((y - 45.0) / organ_radii[1]) ** 2 \
        + ((z - organ_center_z) / organ_radii[2]) ** 2 <= 1
    lab[organ] = 2
    lab[(x - 45.0) ** 2 + (y - 45.0) ** 2 + (z - 54.0) ** 2 <= ball_radius ** 2] = 3
    image = sitk.GetImageFromArray(np.ascontiguousarray(lab.transpose(2, 1, 0)))  # z, y, x
    image.SetSpacing((SPACING,) * 3)
    image.SetOrigin((-45.0, -45.0, 0.0))
    return image


def main(out="out/examples"):
    moving = labels(ball_radius=13.0, organ_center_z=30.0, organ_radii=(15.0, 13.0, 10.0))
    reference = labels(ball_radius=15.5, organ_center_z=28.0, organ_radii=(15.8, 13.6, 9.0))
    result = taoreg.register(moving, reference, label_names={1: "tissue", 2: "organ", 3: "ball"}, fix_outer_boundary=True,
                             force_labels=(3,), estimate_labels=(2,), alternate_cycles=6, log=lambda line: None)
    result.write(os.path.join(out, "label_registration"))
    organs = result.summary["organs"]
    from petsc4py import PETSc

    if PETSc.COMM_WORLD.getRank() == 0:
        for label in (2, 3):
            o = organs[str(label)]
            E = f"{result.E[label]:.1f} ± {result.E_sd[label]:.1f} kPa" if label in result.E_sd else f"{result.E[label]:.0f} kPa (E0, not estimated)"
            print(f"{result.label_names[label]}: Dice {o['dice_before']:.3f} -> {o['dice_after']:.3f}; E {E}")
    return result


if __name__ == "__main__":
    main(*sys.argv[1:2])
