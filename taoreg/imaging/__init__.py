"""Images, in ITK's conventions (physical coordinates in mm, LPS), with SimpleITK.

- io: reading and writing images, refusing unusable ones with one line; headers: what a
  file's header (and a NIfTI file's voxels) says, checked before ITK reads it;
- landmarks: landmark files (CSV, 3D Slicer, elastix);
- grid: voxel grids in physical space, and the checks of images and grids;
- fields: the ITK displacement field of a mesh deformation, warps, carried points;
- refsurface: reference organ surfaces from label images (marching cubes, Taubin);
- metrics: landmark and dense errors, Dice, surface distances, Jacobians of a field;
- report: report.png, its layout and numbers; slices: its display grid and slices in
  physical space; panels: its panels;
- baselines: the intensity-based methods taoreg is compared with (Demons, B-spline);
- inputs, pipeline, result: RegistrationInputs, what register_images() (the library call on
  label images) takes, and its ImageRegistration.

Only io, fields, metrics, report (through slices), slices, baselines and pipeline import
SimpleITK: the simulation modules use grid, and the command line's option table reads
inputs and result; none of these may load its libraries.
"""
