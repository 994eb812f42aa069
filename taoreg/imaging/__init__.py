"""Images, in ITK's conventions (physical coordinates in mm, LPS), with SimpleITK.

- io: reading and writing images, refusing unusable ones with one line; headers: what a
  file's header (and a NIfTI file's voxels) says, checked before ITK reads it;
- landmarks: landmark files (CSV, 3D Slicer, elastix);
- fields: the ITK displacement field of a mesh deformation, warps, carried points;
- refsurface: reference organ surfaces from label images (marching cubes, Taubin);
- metrics: landmark and dense errors, Dice, surface distances, Jacobians of a field;
- report: report.png, its layout and numbers; slices: its display grid and slices in
  physical space; panels: its panels;
- inputs, pipeline, result: RegistrationInputs, what register_images() (the library call on
  label images) takes, and its ImageRegistration.

The voxel grids in physical space are below every package, in taoreg.grid; the baselines
taoreg is compared with are in taoreg.compare.baselines.  Only io, fields, metrics, report
(through slices), slices and pipeline import SimpleITK: the simulation modules use
taoreg.grid, and the command line's option table reads inputs and result; none of these may
load its libraries.
"""
