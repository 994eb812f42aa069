"""CGAL's mesh of a labelled image, through pygalmesh: the task "cgal" that the mesher's child
process runs (mesher.TASKS; the same function runs in-process in the tests).

Its input is the small codes of labels.cgal_codes (with their border of 0) and its output is
in CGAL's frame, voxel (i, j, k) at (i vx, j vy, k vz) in the voxel sizes given;
labels.cgal_mesh maps it to ITK's physical frame (LPS, mm).  Rank 0 only.
"""
import os
import tempfile

import numpy as np

from ..errors import InputError
from ..quiet import captured_stderr, last_line


def run_cgal(codes, voxel_size, size, facet_distance, facet_angle, radius_edge_ratio, exude_bound, seed):
    """CGAL's mesh of the codes (the mesher's task "cgal"): (points in CGAL's frame, tets,
    subdomain ids); InputError for what CGAL cannot mesh."""
    import pygalmesh

    # No perturbation: CGAL's perturber gives a different mesh on each call in the same
    # process even with a fixed seed (it walks sets ordered by memory address); the exuder
    # alone is repeatable and still leaves no tetrahedron below SLIVER_DEGREES in the tests.
    # lloyd and odt are off: they are slow and the exuded mesh is good enough for P1 elasticity.
    # The image goes through an INR file, as in pygalmesh.generate_from_array, which does not
    # pass the exuder's bound on.
    fh, inr = tempfile.mkstemp(suffix=".inr")
    os.close(fh)
    with captured_stderr() as log:
        try:
            pygalmesh.save_inr(codes, voxel_size, inr)
            raw = pygalmesh.generate_from_inr(
                inr, max_cell_circumradius=float(size), max_radius_surface_delaunay_ball=float(size),
                max_facet_distance=float(facet_distance),
                min_facet_angle=float(facet_angle), max_circumradius_edge_ratio=float(radius_edge_ratio),
                lloyd=False, odt=False, perturb=False, exude=True, exude_sliver_bound=float(exude_bound),
                verbose=False, seed=int(seed))
        except MemoryError:
            raise
        except Exception as exc:  # CGAL's errors arrive as RuntimeError or from meshio's reader
            detail = str(exc).strip().splitlines()[0] if str(exc).strip() else last_line(log)
            raise InputError(f"CGAL could not mesh it ({detail or type(exc).__name__})") from None
        finally:
            os.remove(inr)
    return (np.asarray(raw.points, dtype=np.float64), *_tetra(raw))


def _tetra(raw):
    blocks = [i for i, c in enumerate(raw.cells) if c.type == "tetra" and len(c.data)]
    if not blocks:
        raise InputError("CGAL returned no tetrahedra (are size_mm and facet_distance_mm too large for the "
                         "organs?)")
    tets = np.concatenate([raw.cells[i].data for i in blocks]).astype(np.int64)
    refs = np.concatenate([np.asarray(raw.cell_data["medit:ref"][i]).reshape(-1) for i in blocks]).astype(np.int64)
    return tets, refs
