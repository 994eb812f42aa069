"""The mesh-size bound: CGAL's tetrahedron count predicted from a label image, and the sizes
grown so that a mesh stays within MeshingSettings.max_tets.

Before CGAL starts (labels.bounded_mesh), its count is predicted from the codes it will mesh
(label_geometry: the meshed box's volume and the area of the label boundaries inside it),
and sizes beyond reach are grown first (within_reach); a mesh that still comes out above
max_tets is made again with its sizes grown by the margin below.  Sizes in mm, on voxels of
the given spacing (mm); rank 0 (meshing happens there).
"""
from dataclasses import replace

import numpy as np

from ..errors import InputError
from .mesher import available_memory

# A mesh above max_tets is made again with the sizes grown by (count / max_tets)^(1/2) times
# this margin: a graded mesh's count is mostly its surfaces' and falls as size^-2 (a uniform
# one's as size^-3, which this overshoots: a smaller mesh than needed, never a larger one).
MAX_TETS_MARGIN = 1.1
MAX_TETS_TRIES = 4

# Before CGAL starts, its count is predicted from the image, and sizes that would make more
# than MESHER_MAX_TETS x max_tets (its mesh of a graded mesh's tissue is the finer one: 668k
# for 150k on the clinical-size case) are grown first.  The count of a box of volume V whose
# label boundaries inside it have the area A, at size h and facet distance d on voxels of
# smallest spacing s, fitted on the pelvic case of tests/data (h 3 to 8 mm, d 0.05 to 0.75 mm,
# 22k to 1.3M tetrahedra: within 5%):
#     n = V / (0.23 h^3) + (A / s^2) max(0, 0.19 (d / s)^-1.72 - 2.56 (s / h)^2),
# the volume's tetrahedra, and the surfaces' where the facet distance makes them finer than h
# would.  On cases it was not fitted on: the demo's 102,442 within 1%, the clinical-size case's
# 668,383 within 1%, the tests' image within 12%.  With no max_tets, a mesh whose CGAL pass
# would need more memory than is available (MESHER_BYTES_PER_TET; 0.6 kB measured) is refused.
MESHER_MAX_TETS = 4
CGAL_VOLUME_FIT, CGAL_FACET_FIT, CGAL_FACET_EXPONENT, CGAL_SURFACE_FIT = 0.23, 0.19, 1.72, 2.56
MESHER_BYTES_PER_TET = 1024


def label_geometry(codes, spacing):
    """(volume, area) of the meshed box and of the label boundaries inside it (the box's flat
    faces left out: the facet distance does not refine them), in mm^3 and mm^2, from the codes
    (with their border of 0)."""
    voxel = float(np.prod(spacing))
    inside = codes[1:-1, 1:-1, 1:-1]
    area = sum(float(np.count_nonzero(np.diff(inside, axis=a))) * voxel / spacing[a] for a in range(3))
    return float(inside.size) * voxel, area


def predicted_terms(geometry, spacing, settings):
    """CGAL's tetrahedra for a box of this (volume, area), by the fit above: (the volume's,
    the surfaces' where the facet distance refines them)."""
    volume, area = geometry
    s = float(np.min(spacing))
    d = settings.facet_distance(spacing)
    h = settings.size_mm
    finer = CGAL_FACET_FIT * (d / s) ** -CGAL_FACET_EXPONENT - CGAL_SURFACE_FIT * (s / h) ** 2
    return volume / (CGAL_VOLUME_FIT * h ** 3), area / s ** 2 * max(finer, 0.0)


def predicted_tets(geometry, spacing, settings):
    """CGAL's tetrahedra for a box of this (volume, area), by the fit above."""
    return sum(predicted_terms(geometry, spacing, settings))


def within_reach(geometry, spacing, settings, source):
    """The settings, with sizes grown until CGAL's predicted count is within MESHER_MAX_TETS
    x max_tets, and a note saying so (None when nothing changed): the mesh size (and the
    tissue's with it) while the volume's term is the larger, the facet distance while the
    surfaces' is; with no max_tets, an InputError when the mesh would not fit in the memory
    available."""
    n = predicted_tets(geometry, spacing, settings)
    if not settings.max_tets:
        free = available_memory()
        if free is not None and n * MESHER_BYTES_PER_TET > free:
            raise InputError(f"{source}: a mesh at `size_mm` {settings.size_mm:g} (facet distance "
                             f"{settings.facet_distance(spacing):.3g} mm) would have about {n:.2g} tetrahedra and need "
                             f"about {n * MESHER_BYTES_PER_TET / 2**30:.3g} GB, more than the {free / 2**30:.1f} GB "
                             f"available; raise `size_mm` or set `max_tets`", collective=True)
        return settings, None
    bound = MESHER_MAX_TETS * settings.max_tets
    if n <= bound:
        return settings, None
    grown = replace(settings, tissue_size_mm=settings.tissue_size(),
                    facet_distance_mm=settings.facet_distance(spacing))
    for _ in range(200):  # each step grows a size by 1.1 at least
        volume, surface = predicted_terms(geometry, spacing, grown)
        if volume + surface <= bound:
            break
        if volume >= surface:  # each term to half the bound at most: 1 / h^3, and ~ d^-1.72
            f = max(MAX_TETS_MARGIN, (2 * volume / bound) ** (1 / 3))
            grown = replace(grown, size_mm=grown.size_mm * f, tissue_size_mm=grown.tissue_size_mm * f)
        else:
            f = max(MAX_TETS_MARGIN, (2 * surface / bound) ** (1 / CGAL_FACET_EXPONENT))
            grown = replace(grown, facet_distance_mm=grown.facet_distance_mm * f)
    else:
        raise InputError(f"{source}: no mesh size gives at most {bound} tetrahedra (`max_tets` "
                         f"{settings.max_tets}); raise it", collective=True)
    return grown, (f"about {n:.2g} tetrahedra predicted at `size_mm` {settings.size_mm:g} (facet distance "
                   f"{settings.facet_distance(spacing):.3g}) exceed {MESHER_MAX_TETS} x `max_tets` {settings.max_tets}: "
                   f"meshing at {grown.size_mm:.3g} (tissue {grown.tissue_size():.3g}, facet distance "
                   f"{grown.facet_distance_mm:.3g})")
