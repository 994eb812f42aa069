"""The landmark-pair term of the objective: corresponding points the FE map must carry over.

    Phi_L(u) = w/2 sum_i |x_i + u(x_i) - y_i|^2,   dPhi_L/du = P^T [w (x_i + u(x_i) - y_i)]

x_i a point of the moving image (a material point, located in the undeformed mesh), y_i
the same anatomical point in the reference image (mm, ITK physical coordinates); w is
dimensionless: a pair weighs as much as w surface nodes at the same distance.  Each rank
holds its share of the pairs; collective.
"""
import numpy as np

__all__ = ["LandmarkPairs"]


class LandmarkPairs:
    """Phi_L(u), its derivative added into a gradient Vec, its Gauss-Newton part."""

    name = "landmark_pairs"

    def __init__(self, comm, interp, X, Y, weight):
        """interp: PointInterpolation of this rank's moving points X (k, 3); Y (k, 3) their
        reference points; weight w."""
        self.comm, self.interp = comm, interp
        self.X, self.Y = np.asarray(X, dtype=np.float64), np.asarray(Y, dtype=np.float64)
        self.weight = float(weight)
        self.count = comm.allreduce(len(self.X))
        self.value = None
        self.distances = None  # |x_i + u(x_i) - y_i| of all pairs (every rank), last evaluation

    def __call__(self, u, grad=None):
        """Phi_L at the displacement Vec u; with grad, dPhi_L/du added into it (collective)."""
        r = self.X + self.interp.interpolate(u) - self.Y
        if grad is not None:
            self.interp.add_transpose(self.weight * r, grad)
        self.distances = np.concatenate(self.comm.allgather(np.linalg.norm(r, axis=1)))
        self.value = 0.5 * self.weight * float(np.sum(self.distances ** 2))
        return self.value

    def gauss_newton(self, u, directions):
        """G[a, b] = w sum_i a_i . b_i (Phi_L is quadratic in u: exact); collective."""
        d = self.interp.apply(directions)
        G = np.array([[self.weight * float(np.sum(a * b)) for b in d] for a in d]).reshape(len(d), len(d))
        return self.comm.allreduce(G)
