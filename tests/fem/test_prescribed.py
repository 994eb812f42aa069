"""Displacements prescribed in a forward simulation (fem.simulation.simulate's `prescribed`),
against exact solutions, and the consistent nodal loads of a body force."""
import numpy as np
import pytest

from taoreg.errors import InputError
from taoreg.fem import boundary
from taoreg.fem.simulation import simulate
from tests.helpers.meshes import box_mesh, on_rank0

pytestmark = pytest.mark.mpi


def face_nodes(mesh, axis, value):
    return np.flatnonzero(np.isclose(mesh.points[:, axis], value))


def test_a_bar_stretched_by_its_ends_stretches_uniformly(comm):
    """nu = 0: the ends held at u = 0 and u = (d, 0, 0) give u = (d x / L, 0, 0) exactly."""
    L, d = 6.0, 0.3
    mesh = on_rank0(comm, box_mesh, (6, 2, 2), (L, 1.0, 1.0))
    F = prescribed = None
    if comm.rank == 0:
        left, right = face_nodes(mesh, 0, 0.0), face_nodes(mesh, 0, L)
        nodes = np.concatenate([left, right])
        values = np.zeros((len(nodes), 3))
        values[len(left):, 0] = d
        prescribed, F = (nodes, values), np.zeros_like(mesh.points)
    sim = simulate(mesh, F, comm=comm, prescribed=prescribed, E0={None: 4.0}, poisson={None: 0.0})
    assert sim.fixed_nodes == 0 and sim.prescribed_nodes == 18
    if comm.rank == 0:
        exact = np.zeros_like(mesh.points)
        exact[:, 0] = d * mesh.points[:, 0] / L
        assert np.abs(sim.displacement - exact).max() < 1e-9
        assert np.array_equal(sim.displacement[prescribed[0]], prescribed[1])  # imposed exactly
        assert sim.summary()["prescribed_nodes"] == 18


def test_an_affine_field_prescribed_on_the_boundary_is_exact_inside(comm):
    """The patch test through simulate: a linear u on the outer boundary, no forces, one
    material, nothing fixed: u is that field inside too."""
    A = np.array([[0.01, -0.02, 0.005], [0.03, 0.0, -0.01], [0.002, 0.015, -0.02]])
    mesh = on_rank0(comm, box_mesh, (4, 4, 4), (4.0, 4.0, 4.0), (-2.0, -2.0, -2.0))
    F = prescribed = None
    if comm.rank == 0:
        outer = np.flatnonzero(boundary.outer_boundary_nodes(mesh))
        prescribed, F = (outer, mesh.points[outer] @ A.T), np.zeros_like(mesh.points)
    sim = simulate(mesh, F, comm=comm, prescribed=prescribed, E0={None: 7.0}, poisson={None: 0.35})
    if comm.rank == 0:
        assert np.abs(sim.displacement - mesh.points @ A.T).max() < 1e-10


def test_prescribed_displacements_are_refused_where_they_cannot_hold(comm):
    mesh = on_rank0(comm, box_mesh, (2, 2, 2))
    F = on_rank0(comm, np.zeros, (27, 3))
    with pytest.raises(InputError, match="prescribed displacements need the linear material"):
        simulate(mesh, F, comm=comm, prescribed=([0], [[0.0, 0.0, 0.1]]), material="neohookean")
    bottom = on_rank0(comm, face_nodes, mesh, 2, 0.0) if comm.rank == 0 else None
    with pytest.raises(InputError, match=r"prescribed: 9 prescribed node\(s\) are also fixed"):
        simulate(mesh, F, comm=comm, prescribed=(bottom, np.zeros((9, 3))) if comm.rank == 0 else None,
                 fix_outer_boundary=True)
    with pytest.raises(InputError, match="prescribed: expected distinct node indices in 0..26"):
        simulate(mesh, F, comm=comm, prescribed=([0, 0, 1], np.zeros((3, 3))) if comm.rank == 0 else None)
    with pytest.raises(InputError, match="no fixed node"):
        simulate(mesh, F, comm=comm, prescribed=([], np.zeros((0, 3))) if comm.rank == 0 else None)


def test_body_forces_sum_to_the_force_density_times_the_volume():
    mesh = box_mesh((3, 2, 4), (3.0, 2.0, 2.0), regions=lambda c: np.where(c[:, 0] < 1.0, 2, 1))
    b = np.array([0.5, -1.0, 2.0])
    F = boundary.body_forces(mesh, b)
    assert np.allclose(F.sum(axis=0), b * 12.0, rtol=1e-12)
    assert np.allclose(np.cross(F, b), 0.0)  # along b everywhere
    F2 = boundary.body_forces(mesh, b, labels=[2])
    assert np.allclose(F2.sum(axis=0), b * 4.0, rtol=1e-12)
    assert np.all(F2[mesh.points[:, 0] > 1.0 + 1e-9] == 0.0)
    # the moment too: sum x_i f_i is the integral of x b (exact for P1 at the element's centroid)
    first = (mesh.points[mesh.tets].mean(axis=1) * (np.abs(np.linalg.det(
        mesh.points[mesh.tets[:, 1:]] - mesh.points[mesh.tets[:, :1]])) / 6.0)[:, None]).sum(axis=0)
    assert np.allclose(np.einsum("ni,nj->ij", mesh.points, F), np.outer(first, b), rtol=1e-10)
