"""The neo-Hookean element: forces are the energy's gradient, the tangent the forces'
derivative (finite differences), the linear element at F = I."""
import numpy as np

from taoreg.fem import element
from taoreg.fem.neohookean import internal_forces, piola, tangent_blocks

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
