"""Boundary loads and conditions: consistent pressure loads against the divergence theorem."""
import numpy as np
import pytest

from taoreg.fem import boundary
from tests.helpers.meshes import cube_with_organ


def organ_volume_moments(mesh, label):
    """Volume and first moments (integral of x) of a region."""
    t = mesh.tets[mesh.regions == label]
    p = mesh.points[t]
    vol = np.abs(np.einsum("ij,ij->i", p[:, 1] - p[:, 0], np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]))) / 6
    return vol.sum(), (vol[:, None] * p.mean(axis=1)).sum(axis=0)


def test_constant_pressure_on_a_closed_wall_has_no_resultant():
    mesh = cube_with_organ()
    F = boundary.pressure_forces(mesh, {2: 2.5})
    assert np.abs(F).max() > 0.1
    assert np.allclose(F.sum(axis=0), 0.0, atol=1e-10)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_linear_pressure_resultant_is_the_volume_integral_of_its_gradient(axis):
    """For a closed wall, sum_i f_i = int p n dA = int grad p dV, and the moment
    sum_i x_i x f_i = int x x grad p dV: both exact for the consistent loads of a linear p."""
    mesh = cube_with_organ()
    a, b = 1.5, 0.7
    profile = lambda label, x: 1.0 + (b / a) * x[:, axis]  # p = a + b x_axis
    F = boundary.pressure_forces(mesh, {2: a}, profile=profile)
    vol, _ = organ_volume_moments(mesh, 2)
    expect = np.zeros(3)
    expect[axis] = b * vol
    assert np.allclose(F.sum(axis=0), expect, rtol=1e-12, atol=1e-10)
    _, first = organ_volume_moments(mesh, 2)
    pts = mesh.points
    torque = np.cross(pts, F).sum(axis=0)
    e = np.zeros(3)
    e[axis] = 1.0
    assert np.allclose(torque, b * np.cross(first, e), rtol=1e-10, atol=1e-9)


def test_pressure_only_on_the_faces_against_the_given_regions():
    mesh = cube_with_organ()
    F = boundary.pressure_forces(mesh, {1: 1.0}, against=[-1])  # the tissue's outer faces only
    inner = np.unique(mesh.tets[mesh.regions == 2])
    assert np.abs(F[inner]).max() == 0.0
    assert np.allclose(F.sum(axis=0), 0.0, atol=1e-10)  # the outer box is closed too
    assert np.abs(F).max() > 0
