"""P1 tetrahedral linear elasticity: vectorized element kernels over arrays of elements.

Degrees of freedom of an element are ordered node-major: 3*a + i is component i of node a.
"""
import numpy as np


def lame(E, nu):
    """Lamé parameters (lambda, mu) from Young's modulus and Poisson ratio (arrays or scalars)."""
    E = np.asarray(E, dtype=np.float64)
    nu = np.asarray(nu, dtype=np.float64)
    return E * nu / ((1.0 + nu) * (1.0 - 2.0 * nu)), E / (2.0 * (1.0 + nu))


def lame_per_E(nu):
    """(lambda / E, mu / E) and their derivatives in nu: K = E (lambda/E K_lambda + mu/E K_mu),
    with K_lambda, K_mu the element matrices of unit lambda and unit mu (stiffness_blocks is
    linear in both).  Returns (l, m, dl, dm)."""
    nu = np.asarray(nu, dtype=np.float64)
    l = nu / ((1.0 + nu) * (1.0 - 2.0 * nu))
    m = 1.0 / (2.0 * (1.0 + nu))
    dl = (1.0 + 2.0 * nu * nu) / ((1.0 + nu) ** 2 * (1.0 - 2.0 * nu) ** 2)
    dm = -1.0 / (2.0 * (1.0 + nu) ** 2)
    return l, m, dl, dm


def shape_gradients(X):
    """Gradients of the four linear shape functions and the volume of each tetrahedron.

    X: (n, 4, 3) node coordinates.  Returns G (n, 4, 3) with G[e, a] = grad N_a, and V (n,).
    """
    d1, d2, d3 = (X[:, k, :] - X[:, 0, :] for k in (1, 2, 3))
    # grad N_a is the dual basis of the edges from node 0: grad N_1 . d1 = 1, . d2 = . d3 = 0
    c23, c31, c12 = np.cross(d2, d3), np.cross(d3, d1), np.cross(d1, d2)
    det = np.einsum("ij,ij->i", d1, c23)  # 6 V
    G = np.empty_like(X)
    inv = 1.0 / det[:, None]
    G[:, 1, :] = c23 * inv
    G[:, 2, :] = c31 * inv
    G[:, 3, :] = c12 * inv
    G[:, 0, :] = -(G[:, 1, :] + G[:, 2, :] + G[:, 3, :])
    return G, det / 6.0


def stiffness_blocks(G, V, lam, mu):
    """The 3x3 blocks (n, 4, 4, 3, 3) of the element stiffness matrices: [e, a, b, i, j].

    K[a i, b j] = V (lam G_ai G_bj + mu G_aj G_bi + mu delta_ij G_a . G_b)
    Small batches (about 1000 elements) keep the temporaries in cache.
    """
    outer = G[:, :, None, :, None] * G[:, None, :, None, :]  # G_ai G_bj
    vl, vm = (V * lam)[:, None, None, None, None], (V * mu)[:, None, None, None, None]
    K = outer * vl
    K += outer.swapaxes(3, 4) * vm  # G_aj G_bi
    GG = np.einsum("eak,ebk->eab", G, G) * vm[:, :, :, 0, 0]
    for i in range(3):
        K[:, :, :, i, i] += GG
    return K


def stiffness(G, V, lam, mu):
    """Element stiffness matrices (n, 12, 12), dofs ordered 3 a + i."""
    n = len(V)
    return stiffness_blocks(G, V, lam, mu).transpose(0, 1, 3, 2, 4).reshape(n, 12, 12)


def strain(G, ue):
    """Small strain tensors (n, 3, 3) from element gradients and nodal displacements (n, 4, 3)."""
    grad = np.einsum("eai,eaj->eij", ue, G)  # du_i/dx_j
    return 0.5 * (grad + grad.transpose(0, 2, 1))


def deformation_gradients(G, ue):
    """F = I + grad u per element (n, 3, 3) from shape gradients G (n, 4, 3) and nodal u (n, 4, 3)."""
    F = np.matmul(ue.transpose(0, 2, 1), G)  # F_ij = sum_a u_a,i G_a,j (matmul: einsum is slow here)
    F[:, [0, 1, 2], [0, 1, 2]] += 1.0
    return F


def deformation_jacobians(points, tets, U):
    """det(I + grad u) of each tetrahedron under the P1 map x -> x + u(x); <= 0 where it inverts."""
    G, _ = shape_gradients(points[tets])
    return np.linalg.det(deformation_gradients(G, U[tets]))
