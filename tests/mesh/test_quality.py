"""Element quality measures on tetrahedra whose angles are known."""
import numpy as np
import pytest

from taoreg.mesh.quality import quality
from taoreg.mesh.tetmesh import make_mesh


def test_quality_of_known_tetrahedra():
    regular = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1.0]])
    right = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    q = quality(make_mesh(regular, [[0, 1, 2, 3]], [1]))
    assert q["radius_ratio_min"] == pytest.approx(1.0)
    assert q["min_dihedral_deg"] == pytest.approx(np.degrees(np.arccos(1 / 3)))
    q = quality(make_mesh(right, [[0, 1, 2, 3]], [1]))
    assert q["min_dihedral_deg"] == pytest.approx(np.degrees(np.arccos(1 / np.sqrt(3))))
    assert q["max_dihedral_deg"] == pytest.approx(90.0)
