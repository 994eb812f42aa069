"""elastix/transformix point files: a first line 'point' (physical coordinates, which
are ITK's: LPS mm), the number of points, then one point per line as three numbers.

Files of voxel indices ('index') are refused: their meaning depends on an image.
"""
import math

import numpy as np

from ...errors import InputError
from ...output import write_atomically


def read_points(path):
    """(points (k, 3) LPS mm, extra): an elastix point file; extra is empty per point."""
    where = f"landmark file {path}"
    try:
        with open(path, encoding="utf-8-sig") as fh:
            lines = [(n, line.split()) for n, line in enumerate(fh, 1) if line.strip()]
    except UnicodeDecodeError:
        raise InputError(f"{where} is not a text point file") from None
    if not lines:
        raise InputError(f"{where} is empty; an elastix point file starts with the lines 'point' and the count")
    kind = lines[0][1][0].lower()
    if kind == "index":
        raise InputError(f"{where} holds voxel indices ('index'); taoreg reads physical points: "
                         f"give a file starting with 'point'")
    if kind != "point":
        raise InputError(f"{where}: the first line must be 'point' (an elastix point file), found {lines[0][1][0]!r}")
    if len(lines) < 2 or len(lines[1][1]) != 1 or not lines[1][1][0].isdigit():
        raise InputError(f"{where}: the second line must be the number of points")
    count, rows = int(lines[1][1][0]), lines[2:]
    if count != len(rows):
        raise InputError(f"{where}: it announces {count} points but holds {len(rows)}")
    if not rows:
        raise InputError(f"{where} holds no point")
    points = np.empty((len(rows), 3))
    for r, (n, fields) in enumerate(rows):
        try:
            values = [float(v) for v in fields]
        except ValueError:
            values = []
        if len(values) != 3 or not all(math.isfinite(v) for v in values):
            raise InputError(f"{where}, line {n}: {' '.join(fields)!r} is not three finite numbers")
        points[r] = values
    return points, [{} for _ in points]


def write_points(path, points, extra=None):
    """Points (k, 3, LPS mm) as an elastix point file ('point', the count, one per line)."""
    def write(tmp):
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(f"point\n{len(points)}\n")
            for p in points:
                fh.write(" ".join(repr(float(v)) for v in p) + "\n")

    write_atomically(path, ".txt", write)
