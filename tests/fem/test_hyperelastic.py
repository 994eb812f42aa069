"""The neo-Hookean element: forces are the energy's gradient, the tangent the forces'
derivative (finite differences), the linear element at F = I; the model's Newton solve."""
import numpy as np
import pytest

from taoreg.fem import element
from taoreg.fem.hyperelastic import internal_forces, piola, tangent_blocks

RNG = np.random.default_rng(18)


def tets(n=5):
    X = np.array([[0.0, 0, 0], [2, 0, 0], [0, 2, 0], [0, 0, 2]])
    X = X[None] + RNG.normal(scale=0.3, size=(n, 4, 3))
    G, V = element.shape_gradients(X)
    assert np.all(V > 0)
    lam, mu = element.lame(RNG.uniform(5, 30, n), RNG.uniform(0.2, 0.45, n))
    return G, V, lam, mu


def energy(G, V, lam, mu, ue):
    F = np.einsum("eai,eaj->eij", ue, G) + np.eye(3)
    J = np.linalg.det(F)
    C = np.einsum("eki,ekj->eij", F, F)
    return V * (0.5 * mu * (np.trace(C, axis1=1, axis2=2) - 3) - mu * np.log(J) + 0.5 * lam * np.log(J) ** 2)


def test_forces_are_the_energy_gradient_and_the_tangent_their_derivative():
    G, V, lam, mu = tets()
    ue = RNG.normal(scale=0.25, size=(len(V), 4, 3))  # strains of tens of percent
    f, J = internal_forces(G, V, lam, mu, ue)
    assert np.all(J > 0.3)
    K = tangent_blocks(G, V, lam, mu, ue)
    h = 1e-6
    for a in range(4):
        for i in range(3):
            d = np.zeros_like(ue)
            d[:, a, i] = h
            dW = (energy(G, V, lam, mu, ue + d) - energy(G, V, lam, mu, ue - d)) / (2 * h)
            np.testing.assert_allclose(f[:, a, i], dW, rtol=1e-6, atol=1e-8)
            df = (internal_forces(G, V, lam, mu, ue + d)[0] - internal_forces(G, V, lam, mu, ue - d)[0]) / (2 * h)
            np.testing.assert_allclose(K[:, :, a, :, i], df, rtol=1e-5, atol=1e-7)
    # symmetric: the tangent of an energy
    Km = K.transpose(0, 1, 3, 2, 4).reshape(-1, 12, 12)
    np.testing.assert_allclose(Km, Km.transpose(0, 2, 1), atol=1e-9)


def test_at_rest_it_is_linear_elasticity():
    G, V, lam, mu = tets()
    zero = np.zeros((len(V), 4, 3))
    np.testing.assert_allclose(tangent_blocks(G, V, lam, mu, zero), element.stiffness_blocks(G, V, lam, mu),
                               rtol=1e-12, atol=1e-12)
    f, J = internal_forces(G, V, lam, mu, zero)
    assert np.abs(f).max() == 0 and np.all(J == 1)


def test_a_folded_element_has_no_stress():
    F = np.array([np.diag([1.0, 1.0, -0.5]), np.eye(3)])
    P, J, _ = piola(F, np.ones(2), np.ones(2))
    assert J[0] < 0 and np.isnan(P[0]).all() and np.abs(P[1]).max() < 1e-15


# ---------------------------------------------------------------- the model's Newton solve
def stretched_cube(comm, load=6.0):
    """A neo-Hookean cube (organ inside), its bottom fixed, its top face pulled up by `load`
    mN per node: strains of tens of percent.  (model, f) with E set."""
    from taoreg.fem.hyperelastic import HyperelasticModel

    from tests.helpers.meshes import cube_with_organ, on_rank0

    mesh = on_rank0(comm, cube_with_organ)
    fixed = F = None
    if comm.rank == 0:
        z = mesh.points[:, 2]
        fixed = z < 1e-9
        F = np.zeros_like(mesh.points)
        F[z > z.max() - 1e-9, 2] = load
    m = HyperelasticModel(comm, mesh, fixed, {None: 0.3})
    m.set_moduli(np.array([10.0, 20.0]))
    f = m.vec()
    m.scatter_nodal(F, out=f)
    return m, f


def relative_residual(m, u, f):
    r = m.vec()
    m.internal_force(u, r)
    r.axpy(-1.0, f)
    m.zero_fixed(r)
    return r.norm() / f.norm()


@pytest.mark.mpi
def test_continuation_reaches_the_equilibrium_newton_alone_does_not(comm, petsc_options):
    """With Newton held to 3 iterations a solve from rest at the full load fails; the
    continuation's shorter load steps each converge in that many and reach the same state as
    an unrestricted Newton solve."""
    m, f = stretched_cube(comm)
    u = m.vec()
    m.solve(f.copy(), u)
    assert m.newton_solves == 1 and m.newton_iterations > 3  # one solve, more than 3 iterations
    assert relative_residual(m, u, f) < 1e-9
    lin = m.vec()
    m.solve_linear(f.copy(), lin)
    lin.axpy(-1.0, u)
    assert lin.norm() > 0.05 * u.norm()  # a nonlinear state
    U = m.gather_nodal(u)  # in file order: another model may number the dofs otherwise on 2 ranks
    m.destroy()

    petsc_options(hyper_snes_max_it="3")
    m2, f2 = stretched_cube(comm)
    u2 = m2.vec()
    m2.solve(f2.copy(), u2)
    assert m2.newton_solves > 2  # the full step failed, shorter ones succeeded
    assert relative_residual(m2, u2, f2) < 1e-9
    U2 = m2.gather_nodal(u2)
    close = comm.bcast(bool(np.linalg.norm(U2 - U) < 1e-8 * np.linalg.norm(U)) if comm.rank == 0 else None, root=0)
    assert close
    m2.destroy()


@pytest.mark.mpi
def test_loads_beyond_reach_are_one_clear_error(comm, petsc_options):
    """Newton held to one iteration reaches no equilibrium of a large load at any step:
    NoEquilibrium, which the registration turns into a rejected trial point."""
    from taoreg.errors import NoEquilibrium

    petsc_options(hyper_snes_max_it="1")
    m, f = stretched_cube(comm, load=20.0)
    with pytest.raises(NoEquilibrium, match="not reached"):
        m.solve(f, m.vec())
    m.destroy()
