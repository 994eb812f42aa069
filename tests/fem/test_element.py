"""Element kernels: symmetry, rigid-body null space, consistency with the strain energy."""
import numpy as np

from taoreg.fem import element


def random_tets(n, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, 4, 3))
    G, V = element.shape_gradients(X)
    X[V < 0] = X[V < 0][:, [0, 2, 1, 3]]  # positive orientation
    return X


def rigid_modes(X):
    """(n, 12, 6) nodal displacements of the six rigid-body motions of each element."""
    n = len(X)
    modes = np.zeros((n, 4, 3, 6))
    for i in range(3):
        modes[:, :, i, i] = 1.0
    for k, axis in enumerate(np.eye(3)):
        modes[:, :, :, 3 + k] = np.cross(axis, X)
    return modes.reshape(n, 12, 6)


def test_shape_gradients_reproduce_linear_fields():
    X = random_tets(50)
    G, V = element.shape_gradients(X)
    assert np.all(V > 0)
    c, d = np.array([0.3, -1.2, 2.0]), 0.7
    f = X @ c + d  # (n, 4) nodal values of a linear field
    assert np.allclose(np.einsum("ea,eai->ei", f, G), c, atol=1e-11)
    assert np.allclose(G.sum(axis=1), 0.0, atol=1e-11)


def test_stiffness_symmetric_with_rigid_null_space():
    X = random_tets(40, seed=1)
    G, V = element.shape_gradients(X)
    lam, mu = element.lame(np.full(40, 3.0), np.full(40, 0.3))
    K = element.stiffness(G, V, lam, mu)
    scale = np.abs(K).max(axis=(1, 2))[:, None, None]
    assert np.allclose(K, K.transpose(0, 2, 1), atol=1e-13 * scale.max())
    R = rigid_modes(X)
    assert np.all(np.abs(K @ R) < 1e-11 * scale * np.abs(R).max())
    w = np.linalg.eigvalsh(K)
    assert np.all(np.sum(w < 1e-10 * w[:, -1:], axis=1) == 6)  # exactly six zero modes


def test_stiffness_gives_strain_energy_of_uniform_strain():
    X = random_tets(30, seed=2)
    G, V = element.shape_gradients(X)
    E, nu = 2.5, 0.4
    lam, mu = element.lame(np.full(30, E), np.full(30, nu))
    K = element.stiffness(G, V, lam, mu)
    A = np.array([[0.1, 0.02, -0.03], [0.05, -0.2, 0.01], [0.0, 0.04, 0.15]])
    u = (X @ A.T).reshape(30, 12)  # u(x) = A x
    eps = 0.5 * (A + A.T)
    energy = V * (0.5 * lam * np.trace(eps) ** 2 + mu * np.sum(eps * eps))
    assert np.allclose(0.5 * np.einsum("ei,eij,ej->e", u, K, u), energy, rtol=1e-12)
    assert np.allclose(element.strain(G, u.reshape(30, 4, 3)), eps, atol=1e-12)


def test_lame_scales_with_E():
    lam1, mu1 = element.lame(1.0, 0.45)
    lam2, mu2 = element.lame(2.0, 0.45)
    assert np.isclose(lam2, 2 * lam1) and np.isclose(mu2, 2 * mu1)
    assert np.isclose(mu1, 1 / 2.9)
