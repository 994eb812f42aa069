"""Point location in tetrahedral meshes: random points, nodes, edges, faces, degenerate elements."""
import numpy as np
from scipy.spatial import Delaunay

from taoreg.mesh.locate import TetLocator, _affine_maps
from tests.helpers.meshes import box_mesh

RNG = np.random.default_rng(20100414)


def brute_force(points, tets, q):
    """Barycentric coordinates of every query in every tetrahedron, (q, m, 4)."""
    x = points[tets]
    e = x[:, 1:] - x[:, :1]
    lam = np.einsum("qmj,mjk->qmk", q[:, None, :] - x[None, :, 0], np.linalg.inv(e))
    return np.concatenate([1 - lam.sum(axis=2, keepdims=True), lam], axis=2)


def check_located(points, tets, q, cell, bary, tol=1e-10):
    """Each found point is reproduced by its barycentric coordinates in its tetrahedron, and
    that tetrahedron holds it at least as deeply as any other (brute force)."""
    loc = TetLocator(points, tets)
    assert np.all(cell >= 0)
    assert np.allclose(bary.sum(axis=1), 1.0, atol=1e-12)
    assert bary.min() >= -tol
    np.testing.assert_allclose(loc.interpolate(points, cell, bary), q, atol=1e-12)
    np.testing.assert_allclose(np.einsum("qa,qak->qk", bary, points[tets[cell]]), q, atol=1e-12)
    best = brute_force(points, tets, q).min(axis=2).max(axis=1)
    np.testing.assert_allclose(bary.min(axis=1), best, atol=1e-12)


def test_locate_random_points_in_box():
    mesh = box_mesh((5, 4, 3), (2.0, 3.0, 1.5), origin=(-1.0, 0.5, 2.0))
    loc = TetLocator(mesh.points, mesh.tets)
    q = RNG.uniform((-1, 0.5, 2), (1, 3.5, 3.5), size=(3000, 3))
    cell, bary = loc.locate(q)
    check_located(mesh.points, mesh.tets, q, cell, bary)
    outside = np.array([[-1.01, 1, 2.5], [0, 3.6, 2.5], [0, 1, 1.99], [5, 5, 5], [np.nan, 1, 2.5],
                        [-1 - 1e-6, 0.5, 2.0]])
    cell, bary = loc.locate(outside)
    assert np.all(cell == -1) and np.all(bary == 0)


def test_locate_nodes_edges_and_shared_faces():
    mesh = box_mesh((3, 3, 3), (3.0, 3.0, 3.0))
    p, t = mesh.points, mesh.tets
    faces = p[t[:, [[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]]]].mean(axis=2).reshape(-1, 3)
    edges = 0.5 * (p[t[:, [0, 0, 0, 1, 1, 2]]] + p[t[:, [1, 2, 3, 2, 3, 3]]]).reshape(-1, 3)
    for q in (p, faces, edges):
        cell, bary = TetLocator(p, t).locate(q)
        check_located(p, t, q, cell, bary)
    # On a node every tetrahedron around it qualifies equally (min coordinate 0): the lowest index wins.
    cell, _ = TetLocator(p, t).locate(p)
    lowest = np.full(len(p), len(t))
    np.minimum.at(lowest, t.ravel(), np.repeat(np.arange(len(t)), 4))
    assert np.array_equal(cell, lowest)


def test_locate_unstructured_mesh_and_interpolation():
    pts = RNG.uniform(-5, 5, size=(200, 3))
    tets = Delaunay(pts).simplices
    vol = np.einsum("ij,ij->i", pts[tets[:, 1]] - pts[tets[:, 0]],
                    np.cross(pts[tets[:, 2]] - pts[tets[:, 0]], pts[tets[:, 3]] - pts[tets[:, 0]]))
    tets = tets[np.abs(vol) > 1e-9]
    loc = TetLocator(pts, tets)
    q = RNG.uniform(-6, 6, size=(1500, 3))
    cell, bary = loc.locate(q)
    lam = brute_force(pts, tets, q).min(axis=2)
    inside = lam.max(axis=1) >= -1e-10
    assert np.array_equal(cell >= 0, inside)
    check_located(pts, tets, q[inside], cell[inside], bary[inside])
    # A linear field is interpolated exactly; outside rows get the fill value.
    f = pts @ np.array([[1.0, -2.0], [0.5, 0.0], [3.0, 1.0]]) + [1.0, 2.0]
    v = loc.interpolate(f, cell, bary, fill=-7.0)
    np.testing.assert_allclose(v[inside], q[inside] @ np.array([[1.0, -2.0], [0.5, 0.0], [3.0, 1.0]])
                               + [1.0, 2.0], atol=1e-10)
    assert np.all(v[~inside] == -7.0)
    assert loc.interpolate(f[:, 0], cell, bary).shape == (len(q),)


def test_affine_maps_skip_degenerate_tetrahedra():
    pts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0]], dtype=float)
    tets = np.array([[0, 1, 2, 3], [0, 1, 2, 4]])  # the second is flat
    assert np.all(np.isnan(_affine_maps(pts, tets)[:, 1]))
    cell, _ = TetLocator(pts, tets).locate([[0.1, 0.1, 0.1], [0.5, 0.5, 0.0], [0.6, 0.6, 0.0]])
    assert cell.tolist() == [0, 0, -1]
