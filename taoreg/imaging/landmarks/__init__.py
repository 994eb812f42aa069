"""Landmark files, by extension: CSV (`.csv`, a header naming x, y, z), 3D Slicer's `.fcsv`
and `.mrk.json`, and elastix point files (`.txt`, `.pts`).

Points are physical coordinates in mm, LPS (ITK's); Slicer files in RAS are converted on
reading.  Every column of a landmark other than its position is kept (`extra`: one dict
per landmark) and written back with the moved points.  write_moved() writes the table of a
registration's landmarks: id, the input's other columns, the moved point, the moving point,
the displacement and whether the point was inside the mesh.

Modules: formats (a file's format, reading and writing by extension), moved (the table of
carried landmarks), and one per format family: table (CSV), slicer (.fcsv, .mrk.json),
elastix (.txt, .pts).
"""
from .formats import FORMATS, landmark_format, read_landmarks, write_landmarks
from .moved import write_moved

__all__ = ["FORMATS", "landmark_format", "read_landmarks", "write_landmarks", "write_moved"]
