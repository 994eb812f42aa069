"""Landmark files by extension: the format of a file, and reading and writing any of FORMATS
(each family's own module reads and writes it: table, slicer, elastix).

Points are physical coordinates in mm, LPS (ITK's); Slicer files in RAS are converted on
reading.  Every column of a landmark other than its position is kept (`extra`: one dict
per landmark) and written back with the moved points.
"""
import os

import numpy as np

from ...errors import InputError
from . import elastix, slicer, table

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


def read_landmarks(path, csv_system="LPS"):
    """(points (k, 3) LPS mm, extra): the landmarks of a file in any of FORMATS; extra has,
    per landmark, a dict of its other columns or fields.  csv_system: the coordinates of a
    CSV file, "LPS" or "RAS" (x and y negated; the other formats say theirs)."""
    fmt = landmark_format(path)
    if not os.path.isfile(path):
        raise InputError(f"landmark file {path} does not exist")
    points, extra = FORMATS[fmt][0](path)
    return (points * slicer.RAS_TO_LPS if fmt == "csv" and csv_system == "RAS" else points), extra


def checked_points(points, extra):
    """(points (k, 3) float64, extra: a list of k dicts) of landmarks to write; ValueError for
    another shape, a point that is not finite, or another count of rows."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"landmarks must have shape (k, 3), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"{int((~np.all(np.isfinite(p), axis=1)).sum())} landmarks are not finite")
    extra = [{} for _ in p] if extra is None else extra if isinstance(extra, list) else list(extra)
    if len(extra) != len(p):
        raise ValueError(f"{len(extra)} rows of other columns for {len(p)} landmarks")
    return p, extra


def write_landmarks(path, points, names=None, extra=None, csv_system="LPS"):
    """Write landmarks (k, 3, LPS mm) in the format of path's extension, atomically, with
    their other columns (extra) and, for CSV, a `name` column from names; a CSV file in
    csv_system's coordinates ("RAS": x and y negated)."""
    p, extra = checked_points(points, extra)
    if csv_system == "RAS" and landmark_format(path) == "csv":
        p = p * slicer.RAS_TO_LPS
    if names is not None:
        if len(names) != len(p):
            raise ValueError(f"{len(names)} names for {len(p)} landmarks")
        extra = slicer.Rows((dict(row, name=str(n)) for row, n in zip(extra, names)),
                            getattr(extra, "file_fields", None))
    FORMATS[landmark_format(path)][1](path, p, extra)
