"""The image term of the objective: the reference intensities at the deformed positions of the
moving voxels against the moving intensities, through the FE map.

    x_i: the centres of the moving image's voxels inside the mesh (material points, less the
         excluded regions), M_i their intensities, J_i(u) = R(x_i + u(x_i)) the reference's
         there (trilinear), N their number;
    ssd:  Phi_I = w / (2 N var M) sum_i (J_i - M_i)^2
    lncc: Phi_I = w (1 - 1/N sum_i cc_i),  cc = S_MJ^2 / (S_MM S_JJ + eps), the local
          (co)variances over a Gaussian window on the moving grid (normalized convolution
          over the voxels taken, so that the excluded regions do not enter the windows).

Both are dimensionless times the weight w (mm^2), so that Phi_I adds to the surface term in
mm^2: w is what the term is worth when the mean squared difference is twice the moving
image's variance over the voxels (ssd), or when no voxel correlates (lncc).

The sum runs over the moving voxels (Lagrangian): they are located in the undeformed mesh
once, u(x_i) is one MatMult (taoreg.inverse.interpolation) and the derivative
    dPhi_I/du = P^T [dPhi_I/dJ_i grad R(x_i + u(x_i))]
goes into the same adjoint solve as the surface term's.  Over the reference voxels instead
(R(y) against M(phi^-1(y))) each evaluation would locate every voxel in the deformed mesh
again; the two sums differ by the weight det(I + grad u) of each voxel.

Each rank evaluates its share of the voxels and holds the whole reference image; with
lncc the samples are gathered on every rank for the windows (collective).  Intensities
are those given (the caller smooths them); positions are ITK physical coordinates (mm).
"""
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

__all__ = ["IMAGE_METRICS", "Volume", "ImageMisfit"]

IMAGE_METRICS = ("ssd", "lncc")
# eps of lncc, relative to the square of the mean local variance S_MM of the moving image:
# keeps cc finite in flat windows, far below a textured window's S_MM S_JJ.
LNCC_EPS = 1e-4


@dataclass
class Volume:
    """Intensities on a voxel grid, without SimpleITK: values[i, j, k] at the physical point
    origin + A @ (i, j, k) (A: the direction cosines times the spacing, columns per axis)."""

    values: np.ndarray  # (nx, ny, nz) float64
    origin: np.ndarray  # (3,)
    A: np.ndarray  # (3, 3)

    def __post_init__(self):
        self.values = np.ascontiguousarray(self.values, dtype=np.float64)
        self.origin = np.asarray(self.origin, dtype=np.float64)
        self.A = np.asarray(self.A, dtype=np.float64)
        self.Ainv = np.linalg.inv(self.A)
        if min(self.values.shape) < 2:
            raise ValueError(f"an image of {self.values.shape} voxels has an axis of fewer than 2")

    def centres(self, flat):
        """Physical points (k, 3) of the voxels of flat indices in values' C order."""
        ijk = np.stack(np.unravel_index(flat, self.values.shape), axis=1).astype(np.float64)
        return self.origin + ijk @ self.A.T

    def flat_in_box(self, lo, hi):
        """Flat indices (C order) of the voxels of the index box that holds the physical box
        [lo, hi] (mm): the voxels that may lie in it."""
        corners = np.array([[(lo, hi)[(c >> k) & 1][k] for k in range(3)] for c in range(8)], dtype=np.float64)
        q = (corners - self.origin) @ self.Ainv.T
        n = np.array(self.values.shape)
        a = np.clip(np.floor(q.min(axis=0)).astype(np.int64), 0, n - 1)
        b = np.clip(np.ceil(q.max(axis=0)).astype(np.int64), 0, n - 1)
        i, j, k = np.meshgrid(*[np.arange(a[d], b[d] + 1) for d in range(3)], indexing="ij")
        return np.ravel_multi_index((i.ravel(), j.ravel(), k.ravel()), self.values.shape)

    def sample(self, p, gradient=True):
        """Trilinear values at points p (k, 3), and with gradient their exact derivative in p
        (k, 3) (of the interpolant: piecewise smooth).  Beyond the grid the value of the
        nearest face, its derivative across the face 0."""
        n = np.array(self.values.shape)
        q = (np.asarray(p, dtype=np.float64) - self.origin) @ self.Ainv.T
        qc = np.clip(q, 0.0, n - 1.0)
        i0 = np.minimum(np.floor(qc).astype(np.int64), n - 2)
        t = qc - i0
        sx, sy = n[1] * n[2], n[2]
        base = (i0[:, 0] * n[1] + i0[:, 1]) * n[2] + i0[:, 2]
        v = self.values.reshape(-1)
        c = {(a, b, d): v[base + a * sx + b * sy + d] for a in (0, 1) for b in (0, 1) for d in (0, 1)}
        tx, ty, tz = t[:, 0], t[:, 1], t[:, 2]
        # along x, then y, then z
        a = {(b, d): c[0, b, d] + tx * (c[1, b, d] - c[0, b, d]) for b in (0, 1) for d in (0, 1)}
        b0 = a[0, 0] + ty * (a[1, 0] - a[0, 0])
        b1 = a[0, 1] + ty * (a[1, 1] - a[0, 1])
        f = b0 + tz * (b1 - b0)
        if not gradient:
            return f
        dx = {(b, d): c[1, b, d] - c[0, b, d] for b in (0, 1) for d in (0, 1)}
        gx = (dx[0, 0] + ty * (dx[1, 0] - dx[0, 0])) * (1 - tz) + (dx[0, 1] + ty * (dx[1, 1] - dx[0, 1])) * tz
        gy = (a[1, 0] - a[0, 0]) * (1 - tz) + (a[1, 1] - a[0, 1]) * tz
        gz = b1 - b0
        g = np.stack([gx, gy, gz], axis=1)
        g *= (q >= 0.0) & (q <= n - 1.0)  # the constant extension beyond the grid
        return f, g @ self.Ainv


class ImageMisfit:
    """Phi_I(u) and its derivative in u (added into a gradient Vec), its Gauss-Newton part."""

    name = "image"

    def __init__(self, comm, interp, X, M, reference, weight, metric="ssd", variance=None, grid=None,
                 window_voxels=None):
        """interp: PointInterpolation of this rank's voxels; X (k, 3) their positions, M (k,)
        their moving intensities; reference: Volume; weight w (mm^2); metric: IMAGE_METRICS;
        variance: of M over all ranks' voxels (None: computed, collective).  lncc also needs
        grid = (shape, flat indices of all ranks' voxels in rank order, this rank's offset)
        on the moving grid and window_voxels, the window's Gaussian sigma per axis (voxels)."""
        if metric not in IMAGE_METRICS:
            raise ValueError(f"metric must be one of {IMAGE_METRICS}, not {metric!r}")
        self.comm, self.interp, self.reference = comm, interp, reference
        self.X = np.asarray(X, dtype=np.float64)
        self.M = np.asarray(M, dtype=np.float64)
        self.weight, self.metric = float(weight), metric
        self.N = comm.allreduce(len(self.M))
        if variance is None:
            s = comm.allreduce(np.array([self.M.sum(), (self.M ** 2).sum()]))
            variance = s[1] / self.N - (s[0] / self.N) ** 2
        self.variance = max(float(variance), 1e-300)
        self.value = None  # Phi_I of the last evaluation
        if metric == "lncc":
            self._lncc_setup(grid, window_voxels)

    # ---------------------------------------------------------------- evaluation
    def __call__(self, u, grad=None):
        """Phi_I at the displacement Vec u; with grad, dPhi_I/du added into it (collective)."""
        p = self.X + self.interp.interpolate(u)
        if grad is None:
            J = self.reference.sample(p, gradient=False)
            self.value = self._ssd(J) if self.metric == "ssd" else self._lncc(J)[0]
            return self.value
        J, gR = self.reference.sample(p)
        if self.metric == "ssd":
            self.value = self._ssd(J)
            dJ = (self.weight / (self.N * self.variance)) * (J - self.M)
        else:
            self.value, dJ = self._lncc(J, derivative=True)
        self.interp.add_transpose(dJ[:, None] * gR, grad)
        return self.value

    def _ssd(self, J):
        r = J - self.M
        return self.weight / (2.0 * self.N * self.variance) * self.comm.allreduce(float(r @ r))

    def gauss_newton(self, u, directions):
        """G[a, b] = w / (N var M) sum_i (grad R . a_i)(grad R . b_i) for ssd (the Hessian of
        Phi_I without R's curvature); lncc has none here (zeros): its windows couple the
        voxels.  Collective; the same matrix on every rank."""
        G = np.zeros((len(directions), len(directions)))
        if self.metric != "ssd" or not len(directions):
            return self.comm.allreduce(G) if len(directions) else G
        _, gR = self.reference.sample(self.X + self.interp.interpolate(u))
        S = np.stack([np.einsum("ij,ij->i", gR, d) for d in self.interp.apply(directions)], axis=1)
        G = (self.weight / (self.N * self.variance)) * (S.T @ S)
        return self.comm.allreduce(G)

    # ---------------------------------------------------------------- lncc
    def _lncc_setup(self, grid, window_voxels):
        shape, flat, offset = grid
        ijk = np.stack(np.unravel_index(flat, shape), axis=1)
        lo, hi = ijk.min(axis=0), ijk.max(axis=0) + 1
        self._box = tuple(hi - lo)
        self._where = np.ravel_multi_index(tuple((ijk - lo).T), self._box)  # all voxels, in rank order
        self._mine = slice(offset, offset + len(self.M))
        self._sigma = np.asarray(window_voxels, dtype=np.float64)
        self._m = self._scatter(np.ones(len(flat)))
        M_all = np.concatenate(self.comm.allgather(self.M))
        self._I = self._scatter(M_all)
        self._W = self._G(self._m)
        inside = self._m > 0
        self._inside = inside
        self._Ibar = np.where(inside, self._G(self._I) / np.where(inside, self._W, 1.0), 0.0)
        Sii = np.where(inside, self._G(self._I * self._I) / np.where(inside, self._W, 1.0) - self._Ibar ** 2, 0.0)
        self._Sii = np.maximum(Sii, 0.0)
        self._eps = LNCC_EPS * float(self._Sii[inside].mean()) ** 2 + 1e-300

    def _scatter(self, values):
        out = np.zeros(int(np.prod(self._box)))
        out[self._where] = values
        return out.reshape(self._box)

    def _G(self, a):
        # zero padding: the filter is then self-adjoint, which the derivative below uses
        return ndimage.gaussian_filter(a, self._sigma, mode="constant", cval=0.0)

    def _lncc(self, J, derivative=False):
        J_all = self._scatter(np.concatenate(self.comm.allgather(J)))  # I is 0 outside the voxels
        inside, W = self._inside, np.where(self._inside, self._W, 1.0)
        Jbar = self._G(J_all) / W
        P = self._G(self._I * J_all) / W
        Q = self._G(J_all * J_all) / W
        Sij = P - self._Ibar * Jbar
        Sjj = Q - Jbar ** 2
        D = self._Sii * Sjj + self._eps
        cc = np.where(inside, Sij * Sij / D, 0.0)
        value = self.weight * (1.0 - cc.sum() / self.N)
        if not derivative:
            return value, None
        d_Sij = 2.0 * Sij / D
        d_Sjj = -Sij * Sij * self._Sii / (D * D)
        d_Jbar = -self._Ibar * d_Sij - 2.0 * Jbar * d_Sjj
        scale = np.where(inside, 1.0 / W, 0.0)
        a, b, c = self._G(d_Jbar * scale), self._G(d_Sij * scale), self._G(d_Sjj * scale)
        dJ = (a + self._I * b + 2.0 * J_all * c).reshape(-1)[self._where]
        return value, (-self.weight / self.N) * dJ[self._mine]
