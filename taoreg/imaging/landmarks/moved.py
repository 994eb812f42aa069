"""The table of a registration's carried landmarks (landmarks.csv): id, the input's other
columns, the moved point, the moving point, the displacement and whether the point was
inside the mesh, and with reference landmarks the errors before and after.

Points are physical coordinates in mm, LPS; the moved point is x + u(x), in the reference
anatomy, u the FE map (moving -> reference).
"""
import numpy as np

from . import table
from .formats import checked_points
from .slicer import RAS_TO_LPS

OWN = ("id", "x", "y", "z", "moving_x", "moving_y", "moving_z", "dx", "dy", "dz", "inside_mesh")
EVALUATED = ("error_mm", "error_before_mm")


def write_moved(path, moving, moved, extra, inside, reference=None, system="LPS"):
    """The CSV table of carried landmarks: id (the input's, else 1, 2, ...), the input's
    other columns, x, y, z (the moved point x + u(x), reference space), moving_x, moving_y,
    moving_z (the input point), dx, dy, dz (u(x), mm) and inside_mesh (1, or 0 for a point
    outside the mesh, which is not moved); with reference points (the same landmarks in the
    reference), error_mm and error_before_mm, their distances to the moved and the moving
    points.  system "RAS": the points and displacements in RAS (x and y negated)."""
    moving, extra = checked_points(moving, extra)
    moved, _ = checked_points(moved, None)
    if system == "RAS":  # the errors are distances: the same in either
        moving, moved = moving * RAS_TO_LPS, moved * RAS_TO_LPS
        reference = None if reference is None else checked_points(reference, None)[0] * RAS_TO_LPS
    own = OWN + (EVALUATED if reference is not None else ())
    lower = lambda row: {k.lower(): v for k, v in row.items()}  # noqa: E731
    others = list(dict.fromkeys(k for row in extra for k in row if k.lower() not in own))
    rows = []
    for k, (x, y, row, hit) in enumerate(zip(moving, moved, extra, inside)):
        ident = lower(row).get("id", k + 1)
        rows.append([ident] + [row.get(c, "") for c in others] + list(y) + list(x) + list(y - x) + [int(bool(hit))])
    if reference is not None:
        reference, _ = checked_points(reference, None)
        for row, x, y, r in zip(rows, moving, moved, reference):
            row += [float(np.linalg.norm(y - r)), float(np.linalg.norm(x - r))]
    table.write_table(path, ["id"] + others + list(own[1:]), rows)
