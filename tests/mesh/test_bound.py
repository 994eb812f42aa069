"""The mesh-size bound: CGAL's count predicted from the image, and sizes grown before CGAL starts."""
import numpy as np
import pytest

from taoreg.errors import InputError
from taoreg.mesh.bound import MESHER_MAX_TETS, label_geometry, predicted_tets
from taoreg.mesh.labels import MeshingSettings, cgal_codes, mesh_from_labels
from tests.helpers.labelimage import OPTS, ORGANS, SPACING, TISSUE, organ_labels, to_image


@pytest.fixture(scope="module")
def labels():
    return organ_labels()


def test_meshing_is_bounded_before_it_starts(labels):
    """A mesh size far too small (1e-9 mm: CGAL would mesh without end) is grown before CGAL
    starts, to about MESHER_MAX_TETS x max_tets predicted; with no bound, one that would not
    fit in memory is refused at once."""
    import time

    img = to_image(labels, np.eye(3))
    t0 = time.time()
    m = mesh_from_labels(img, ORGANS, TISSUE, **dict(OPTS, size_mm=1e-9, facet_distance_mm=1e-9, max_tets=5000))
    assert time.time() - t0 < 60 and len(m.tets) <= 5000
    assert any("predicted at `size_mm` 1e-09" in n and f"exceed {MESHER_MAX_TETS} x `max_tets` 5000" in n
               for n in m.notes), m.notes
    # only the size that makes the count grows: here the mesh size, not the facet distance
    m = mesh_from_labels(img, ORGANS, TISSUE, **dict(OPTS, size_mm=1e-9, max_tets=5000))
    note = next(n for n in m.notes if "predicted at" in n)
    assert note.endswith(", facet distance 0.5)") and len(m.tets) <= 5000, note
    with pytest.raises(InputError, match="would have about .* tetrahedra and need about .* GB, more than"):
        mesh_from_labels(img, ORGANS, TISSUE, **dict(OPTS, size_mm=1e-9, max_tets=0))


def test_the_predicted_count_is_cgals_within_a_third(labels):
    img = to_image(labels, np.eye(3))
    for opts in (OPTS, dict(OPTS, size_mm=5.0), dict(OPTS, facet_distance_mm=0.25)):
        m = mesh_from_labels(img, ORGANS, TISSUE, **dict(opts, tissue_size_mm=opts["size_mm"]))
        lo, hi = m.roi
        roi = labels[lo[0]:hi[0] + 1, lo[1]:hi[1] + 1, lo[2]:hi[2] + 1]
        codes, _ = cgal_codes(roi, ORGANS, TISSUE, ())
        n = predicted_tets(label_geometry(codes, SPACING), SPACING, MeshingSettings(**opts))
        assert 0.75 < n / len(m.tets) < 1.33, (opts, n, len(m.tets))
