"""Tetrahedral meshes: arrays, files, meshing, distribution over ranks, point location.

- tetmesh: TetMesh (points, tets, regions in mm), validation, orientation, boundary faces;
- io: reading the meshes of other tools with meshio;
- labels: conforming multi-material meshes of label images with CGAL (MeshingSettings);
- cgal: CGAL's mesh of the label codes, the task the mesher's child process runs;
- bound: CGAL's tetrahedron count predicted from the image, and the sizes grown to keep a
  mesh within max_tets;
- mesher, grading: the meshers' child process; the tissue's graded mesh (gmsh);
- quality: dihedral angles, slivers, radius ratios;
- cad: meshes of CAD shapes with gmsh (the phantom, verification geometries);
- partition, distribute: splitting the node graph over ranks and sending each rank its part;
- locate: which tetrahedron holds a point, with its barycentric coordinates.
"""
