"""P1 tetrahedral linear elasticity: vectorized element kernels over arrays of elements.

Degrees of freedom of an element are ordered node-major: 3*a + i is component i of node a.
"""
import numpy as np


def lame(E, nu):
    """Lamé parameters (lambda, mu) from Young's modulus and Poisson ratio (arrays or scalars)."""
    E = np.asarray(E, dtype=np.float64)
    nu = np.asarray(nu, dtype=np.float64)
    return E * nu / ((1.0 + nu) * (1.0 - 2.0 * nu)), E / (2.0 * (1.0 + nu))


def shape_gradients(X):
    """Gradients of the four linear shape functions and the volume of each tetrahedron.

    X: (n, 4, 3) node coordinates.  Returns G (n, 4, 3) with G[e, a] = grad N_a, and V (n,).
    """
    D = X[:, 1:, :] - X[:, :1, :]  # rows are the edges from node 0
    V = np.linalg.det(D) / 6.0
    # x - x0 = D^T xi, so grad xi = D^-T: row a of D^-T is the gradient of N_{a+1}.
    G = np.empty_like(X)
    G[:, 1:, :] = np.linalg.inv(D).transpose(0, 2, 1)
    G[:, 0, :] = -G[:, 1:, :].sum(axis=1)
    return G, V


def stiffness(G, V, lam, mu):
    """Element stiffness matrices (n, 12, 12) of isotropic linear elasticity.

    K[a i, b j] = V (lam G_ai G_bj + mu G_aj G_bi + mu delta_ij G_a . G_b)
    """
    n = len(V)
    outer = G[:, :, :, None, None] * G[:, None, None, :, :]  # [e, a, i, b, j] = G_ai G_bj
    K = lam[:, None, None, None, None] * outer
    K += mu[:, None, None, None, None] * outer.transpose(0, 1, 4, 3, 2)  # G_aj G_bi
    GG = np.einsum("eak,ebk->eab", G, G)
    idx = np.arange(3)
    K[:, :, idx, :, idx] += (mu[:, None, None] * GG)[None]  # delta_ij term, [i, e, a, b]
    K *= V[:, None, None, None, None]
    return K.reshape(n, 12, 12)


def strain(G, ue):
    """Small strain tensors (n, 3, 3) from element gradients and nodal displacements (n, 4, 3)."""
    grad = np.einsum("eai,eaj->eij", ue, G)  # du_i/dx_j
    return 0.5 * (grad + grad.transpose(0, 2, 1))
