"""Landmark files, by extension: CSV (`.csv`, a header naming x, y, z), 3D Slicer's `.fcsv`
and `.mrk.json`, and elastix point files (`.txt`, `.pts`).

Points are physical coordinates in mm, LPS (ITK's); Slicer files in RAS are converted on
reading.  Every column of a landmark other than its position is kept (`extra`: one dict
per landmark) and written back with the moved points.  write_moved() writes the table of a
registration's landmarks: id, the input's other columns, the moved point, the moving point,
the displacement and whether the point was inside the mesh.
"""
import os

import numpy as np

from ...errors import InputError
from . import elastix, slicer, table

__all__ = ["FORMATS", "landmark_format", "read_landmarks", "write_landmarks", "write_moved"]

# format name -> (reader, writer, the extension of the file written in that format)
FORMATS = {
    "csv": (table.read_csv, table.write_csv, ".csv"),
    "fcsv": (slicer.read_fcsv, slicer.write_fcsv, ".fcsv"),
    "mrk.json": (slicer.read_mrk_json, slicer.write_mrk_json, ".mrk.json"),
    "elastix": (elastix.read_points, elastix.write_points, ".txt"),
}
EXTENSIONS = {".csv": "csv", ".fcsv": "fcsv", ".mrk.json": "mrk.json", ".txt": "elastix", ".pts": "elastix"}


def landmark_format(path):
    """The format of a landmark file from its extension; InputError naming the file when
    the extension is not one taoreg reads."""
    name = os.fspath(path).lower()
    for ext, fmt in EXTENSIONS.items():
        if name.endswith(ext):
            return fmt
    raise InputError(f"landmark file {path}: unknown extension (taoreg reads {', '.join(EXTENSIONS)})")


def read_landmarks(path):
    """(points (k, 3) LPS mm, extra): the landmarks of a file in any of FORMATS; extra has,
    per landmark, a dict of its other columns or fields."""
    fmt = landmark_format(path)
    if not os.path.isfile(path):
        raise InputError(f"landmark file {path} does not exist")
    return FORMATS[fmt][0](path)


def _points(points, extra):
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"landmarks must have shape (k, 3), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"{int((~np.all(np.isfinite(p), axis=1)).sum())} landmarks are not finite")
    extra = [{} for _ in p] if extra is None else list(extra)
    if len(extra) != len(p):
        raise ValueError(f"{len(extra)} rows of other columns for {len(p)} landmarks")
    return p, extra


def write_landmarks(path, points, names=None, extra=None):
    """Write landmarks (k, 3) in the format of path's extension, atomically, with their
    other columns (extra) and, for CSV, a `name` column from names."""
    p, extra = _points(points, extra)
    if names is not None:
        if len(names) != len(p):
            raise ValueError(f"{len(names)} names for {len(p)} landmarks")
        extra = [dict(row, name=str(n)) for row, n in zip(extra, names)]
    FORMATS[landmark_format(path)][1](path, p, extra)


OWN = ("id", "x", "y", "z", "moving_x", "moving_y", "moving_z", "dx", "dy", "dz", "inside_mesh")
EVALUATED = ("error_mm", "error_before_mm")


def write_moved(path, moving, moved, extra, inside, reference=None):
    """The CSV table of carried landmarks: id (the input's, else 1, 2, ...), the input's
    other columns, x, y, z (the moved point x + u(x), reference space), moving_x, moving_y,
    moving_z (the input point), dx, dy, dz (u(x), mm) and inside_mesh (1, or 0 for a point
    outside the mesh, which is not moved); with reference points (the same landmarks in the
    reference), error_mm and error_before_mm, their distances to the moved and the moving
    points."""
    moving, extra = _points(moving, extra)
    moved, _ = _points(moved, None)
    own = OWN + (EVALUATED if reference is not None else ())
    lower = lambda row: {k.lower(): v for k, v in row.items()}  # noqa: E731
    others = list(dict.fromkeys(k for row in extra for k in row if k.lower() not in own))
    rows = []
    for k, (x, y, row, hit) in enumerate(zip(moving, moved, extra, inside)):
        ident = lower(row).get("id", k + 1)
        rows.append([ident] + [row.get(c, "") for c in others] + list(y) + list(x) + list(y - x) + [int(bool(hit))])
    if reference is not None:
        reference, _ = _points(reference, None)
        for row, x, y, r in zip(rows, moving, moved, reference):
            row += [float(np.linalg.norm(y - r)), float(np.linalg.norm(x - r))]
    table.write_table(path, ["id"] + others + list(own[1:]), rows)
