"""The loaded organs' walls (taoreg.inverse.walls): their pressure modes and the pressure basis."""
import numpy as np
import pytest

from taoreg.fem import boundary
from taoreg.inverse.walls import pressure_basis, wall_modes
from tests.helpers.meshes import ball_surface, cube_with_organ


def test_wall_modes_of_a_sphere_are_its_spherical_harmonics():
    """On a sphere of radius R the Laplace-Beltrami eigenvalues are l (l + 1) / R^2 with
    multiplicity 2 l + 1: mode 0 is constant, modes 1-3 linear (l = 1), 4-8 quadratic."""
    R = 5.0
    s = ball_surface((0.0, 0.0, 0.0), R, voxel=0.4)
    nodes, v = wall_modes(s.vertices, s.triangles, 9)
    x = s.vertices[nodes]
    assert v.shape == (len(nodes), 9)
    assert np.allclose(v[:, 0], 1.0)  # constant, unit RMS
    # modes 1-3 span the linear functions x, y, z: least squares reproduces them
    for k in (1, 2, 3):
        coef, res, *_ = np.linalg.lstsq(x, v[:, k], rcond=None)
        assert np.linalg.norm(x @ coef - v[:, k]) < 0.03 * np.linalg.norm(v[:, k])
    # modes 4-8 are quadratic and orthogonal to the constant and the linear ones
    quad = np.column_stack([np.ones(len(x)), x, x[:, [0]] * x, x[:, [1]] * x[:, 1:], x[:, [2]] ** 2])
    for k in range(4, 9):
        coef, *_ = np.linalg.lstsq(quad, v[:, k], rcond=None)
        assert np.linalg.norm(quad @ coef - v[:, k]) < 0.05 * np.linalg.norm(v[:, k])
        lin, *_ = np.linalg.lstsq(quad[:, :4], v[:, k], rcond=None)
        assert np.linalg.norm(quad[:, :4] @ lin) < 0.05 * np.linalg.norm(v[:, k])


def test_first_mode_is_the_uniform_pressure():
    mesh = cube_with_organ()
    fixed = np.zeros(len(mesh.points), dtype=bool)
    B, terms = pressure_basis(mesh, [2], [2], fixed, 3)
    assert terms == [(2, "mode0"), (2, "mode1"), (2, "mode2")]
    uniform = boundary.pressure_forces(mesh, {2: 1.0}, against=[1, -1])
    np.testing.assert_allclose(B[:, 0].toarray().ravel(), uniform.ravel(), atol=1e-12)
    # the next modes are other loads, of comparable size (unit RMS pressure, as the uniform one)
    for k in (1, 2):
        col = B[:, k].toarray().ravel()
        assert 0.1 * np.abs(uniform).max() < np.abs(col).max() < 10 * np.abs(uniform).max()
        assert abs(col @ uniform.ravel()) < 0.9 * np.linalg.norm(col) * np.linalg.norm(uniform)


@pytest.mark.parametrize("count", [1, 5])
def test_fixed_nodes_carry_no_load(count):
    mesh = cube_with_organ()
    fixed = np.zeros(len(mesh.points), dtype=bool)
    fixed[np.unique(mesh.tets[mesh.regions == 2])[:5]] = True
    B, _ = pressure_basis(mesh, [2], [2], fixed, count)
    F = B.toarray().reshape(len(mesh.points), 3, -1)
    assert F.shape[-1] == count
    assert np.abs(F[fixed]).max() == 0.0
