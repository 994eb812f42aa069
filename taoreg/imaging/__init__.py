"""Images, in ITK's conventions (physical coordinates in mm, LPS), with SimpleITK.

- io: reading and writing images, refusing unusable ones with one line;
- landmarks: landmark CSV files;
- grid: voxel grids in physical space, and the checks of images and grids;
- fields: the ITK displacement field of a mesh deformation, warps, carried points;
- refsurface: reference organ surfaces from label images (marching cubes, Taubin);
- metrics: landmark and dense errors, Dice, surface distances, Jacobians of a field;
- report: report.png;
- baselines: the intensity-based methods taoreg is compared with (Demons, B-spline);
- pipeline, result: register_images(), the library call on label images, and its
  ImageRegistration.

Only io, fields, metrics, report, baselines and pipeline import SimpleITK: the simulation
modules use grid and must not load its libraries.
"""
