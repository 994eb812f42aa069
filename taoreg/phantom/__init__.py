"""A pelvis-like phantom with known truth, for the comparison, the benchmarks and the tests.

- anatomy: the labels, the Geometry of the organs and the bone, the gmsh model and its mesh
  (pelvis_mesh), in mm, LPS;
- simulation: the truth simulation (simulate: pressure on the bladder and rectum walls, the
  bone fixed, and optionally more forces and prescribed displacements) and the deformed mesh;
- loads: the variants' other loads (a probe's pressure, displacements prescribed on the
  block's faces, gravity);
- case: a phantom case written as files (make_phantom), and its variants;
- synth: the CT-like images, label maps and landmarks of a case.

The command line is taoreg.phantom.cli (python -m taoreg.phantom; its options in cli.py).
"""
from .anatomy import BLADDER, BONE, CENTRAL, IMAGE_LABEL, NAMES, PROSTATE, RECTUM, TISSUE, Geometry, build, pelvis_mesh
from .simulation import deformed, simulate

__all__ = ["BLADDER", "BONE", "CENTRAL", "IMAGE_LABEL", "NAMES", "PROSTATE", "RECTUM", "TISSUE", "Geometry", "build",
           "deformed", "pelvis_mesh", "simulate"]
