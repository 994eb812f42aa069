"""The compressible neo-Hookean material: its stress and tangent per P1 tetrahedron, vectorized.

    W(F) = mu/2 (tr F^T F - 3) - mu ln J + lambda/2 (ln J)^2,      J = det F,  F = I + grad u
    P = dW/dF = mu (F - F^-T) + lambda ln J F^-T                   (first Piola-Kirchhoff)
    A_iJkL = dP_iJ/dF_kL = mu d_ik d_JL + (mu - lambda ln J) Finv_Li Finv_Jk + lambda Finv_Ji Finv_Lk

lambda and mu are the Lamé parameters of E and nu (element.lame), so that at F = I, A is
the linear elasticity tensor and the tangent is K(E): for small displacements the model is
the linear one.  W grows without bound as J -> 0: no load folds an element.

Total Lagrangian: F and P are of the reference (undeformed) configuration; the arrays are
(n, ...) over n elements, G (n, 4, 3) the shape gradients (1/mm) and V (n,) the volumes
(mm^3) of element.shape_gradients, ue (n, 4, 3) the displacements (mm) of their nodes,
lam and mu (n,) in kPa: internal forces in mN.  Pure numpy, per rank (no communication).
"""
import numpy as np

from .element import deformation_gradients


def det_inv(F):
    """(det F (n,), F^-1 (n, 3, 3)) of 3x3 matrices by cofactors (numpy's batched inv is
    several times slower on small matrices); the inverse is NaN where det F = 0."""
    a = F
    c = np.empty_like(F)
    c[:, 0, 0] = a[:, 1, 1] * a[:, 2, 2] - a[:, 1, 2] * a[:, 2, 1]
    c[:, 0, 1] = a[:, 0, 2] * a[:, 2, 1] - a[:, 0, 1] * a[:, 2, 2]
    c[:, 0, 2] = a[:, 0, 1] * a[:, 1, 2] - a[:, 0, 2] * a[:, 1, 1]
    c[:, 1, 0] = a[:, 1, 2] * a[:, 2, 0] - a[:, 1, 0] * a[:, 2, 2]
    c[:, 1, 1] = a[:, 0, 0] * a[:, 2, 2] - a[:, 0, 2] * a[:, 2, 0]
    c[:, 1, 2] = a[:, 0, 2] * a[:, 1, 0] - a[:, 0, 0] * a[:, 1, 2]
    c[:, 2, 0] = a[:, 1, 0] * a[:, 2, 1] - a[:, 1, 1] * a[:, 2, 0]
    c[:, 2, 1] = a[:, 0, 1] * a[:, 2, 0] - a[:, 0, 0] * a[:, 2, 1]
    c[:, 2, 2] = a[:, 0, 0] * a[:, 1, 1] - a[:, 0, 1] * a[:, 1, 0]
    det = a[:, 0, 0] * c[:, 0, 0] + a[:, 0, 1] * c[:, 1, 0] + a[:, 0, 2] * c[:, 2, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        c /= det[:, None, None]
    return det, c


def piola(F, lam, mu):
    """(P (n, 3, 3), J (n,), Finv (n, 3, 3)); P is NaN where J <= 0 (no such state)."""
    J, Finv = det_inv(F)
    bad = J <= 0.0
    Finv[bad] = np.eye(3)
    FinvT = Finv.transpose(0, 2, 1)
    logJ = np.log(np.where(bad, 1.0, J))
    P = mu[:, None, None] * (F - FinvT) + (lam * logJ)[:, None, None] * FinvT
    P[bad] = np.nan
    return P, J, Finv


def internal_forces(G, V, lam, mu, ue):
    """Element internal forces (n, 4, 3): f_a,i = V P_iJ G_aJ; and J (n,)."""
    P, J, _ = piola(deformation_gradients(G, ue), lam, mu)
    return V[:, None, None] * np.matmul(G, P.transpose(0, 2, 1)), J


def tangent_blocks(G, V, lam, mu, ue):
    """The element tangents d f_int / d u as 3x3 blocks (n, 4, 4, 3, 3): [e, a, b, i, k] =
    V G_aJ A_iJkL G_bL."""
    J, Finv = det_inv(deformation_gradients(G, ue))
    logJ = np.log(np.maximum(J, 1e-300))
    # Finv^T G_a: the spatial gradients' pull-back, h[e, a, i] = Finv_Ji G_aJ
    h = np.matmul(G, Finv)
    GG = np.matmul(G, G.transpose(0, 2, 1))
    vm = (V * mu)[:, None, None, None, None]
    c1 = (V * (mu - lam * logJ))[:, None, None, None, None]
    vl = (V * lam)[:, None, None, None, None]
    # mu d_ik G_a.G_b
    K = np.zeros((len(V), 4, 4, 3, 3))
    for i in range(3):
        K[:, :, :, i, i] += vm[:, :, :, 0, 0] * GG
    # (mu - lambda ln J) Finv_Li Finv_Jk G_aJ G_bL = c1 h_b,i h_a,k
    K += c1 * h[:, None, :, :, None] * h[:, :, None, None, :]
    # lambda Finv_Ji Finv_Lk G_aJ G_bL = lambda h_a,i h_b,k
    K += vl * h[:, :, None, :, None] * h[:, None, :, None, :]
    return K
