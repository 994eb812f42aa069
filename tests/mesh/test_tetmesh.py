"""Mesh arrays: validation, orientation, unused nodes, boundary faces."""
import numpy as np
import pytest

from taoreg.errors import InputError
from taoreg.mesh.tetmesh import boundary_faces, make_mesh, signed_volumes
from tests.helpers.meshes import box_mesh

TET = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])


def test_non_finite_coordinates():
    p = TET.copy()
    p[2, 1] = np.nan
    with pytest.raises(InputError, match="1 nodes have non-finite coordinates"):
        make_mesh(p, [[0, 1, 2, 3]], [1])


def test_degenerate_tetrahedra_counted_with_worst():
    p = np.vstack([TET, [[0.5, 0.5, 0.0]]])  # node 4 in the plane of nodes 0, 1, 2
    with pytest.raises(InputError, match=r"2 degenerate \(zero-volume\) tetrahedra; worst: tetrahedron"):
        make_mesh(p, [[0, 1, 2, 3], [0, 1, 2, 4], [0, 4, 1, 2]], [1, 1, 1])


def test_reversed_orientation_fixed_and_unused_nodes_dropped():
    p = np.vstack([[9, 9, 9], TET])  # node 0 is not used by any element
    m = make_mesh(p, [[1, 3, 2, 4]], [3])
    assert len(m.points) == 4 and m.node_ids.tolist() == [1, 2, 3, 4]
    assert np.all(signed_volumes(m.points, m.tets) > 0)
    assert any("reoriented 1" in n for n in m.notes) and any("dropped 1" in n for n in m.notes)


def test_boundary_faces_of_two_regions():
    box = box_mesh((2, 2, 2), (2.0, 2.0, 2.0), regions=lambda c: 1 + (c[:, 0] > 1))
    faces, inner, outer = boundary_faces(box.tets, box.regions)
    # outside: 6 sides x 4 squares x 2 triangles; interface: 4 squares x 2 triangles, seen twice
    assert np.sum(outer < 0) == 48
    assert np.sum(outer >= 0) == 16
    # outward normals: on the interface x = 1, region 1 faces point to +x
    x = box.points[faces]
    n = np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0])
    iface = (inner == 1) & (outer == 2)
    assert np.all(n[iface, 0] > 0)
    c = x.mean(axis=1)
    out = outer < 0
    assert np.all(np.einsum("ij,ij->i", n[out], c[out] - 1.0) > 0)
