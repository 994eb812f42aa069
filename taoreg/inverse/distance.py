"""Signed distance maps of closed triangle surfaces, with a smooth tricubic B-spline interpolant.

The map is sampled on a regular grid around the surface (spacing h, margin m): exact
point-to-triangle distances within 2h of the surface (all that the spline uses at the
surface), cheaper upper bounds close to the distance beyond, and the sign from the parity of the
crossings of rays along z.  The interpolant is a cubic B-spline through the samples, so its
value and its gradient come from the same function: d(v, S) and its derivative agree
exactly.  Outside the grid the map continues as phi(clamp(p)) + |p - clamp(p)|: continuous,
growing like a distance, never NaN.  Negative inside.
"""
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

BAND = 2.0  # grid spacings within which the samples are exact: all a B-spline at the surface uses
MID_FIELD = 10.0  # grid spacings within which the far field is the distance to the nearest vertex


def _closest_params(d1, d2, abab, acac, abac):
    """Barycentric (s, t) of the point of a triangle closest to p: q = a + s ab + t ac.

    d1 = ab.(p-a), d2 = ac.(p-a); the region tests of Ericson (Real-Time Collision Detection,
    5.1.5), written with these two dot products per point and three per triangle.
    """
    d3, d4 = d1 - abab, d2 - abac  # ab.(p-b), ac.(p-b)
    d5, d6 = d1 - abac, d2 - acac  # ab.(p-c), ac.(p-c)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        den = 1.0 / (va + vb + vc)
        s, t = vb * den, vc * den  # inside the face
        t_ab = d1 / (d1 - d3)
        t_ac = d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
    on_bc = (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)
    s, t = np.where(on_bc, 1 - t_bc, s), np.where(on_bc, t_bc, t)
    on_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    s, t = np.where(on_ac, 0.0, s), np.where(on_ac, t_ac, t)
    on_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    s, t = np.where(on_ab, t_ab, s), np.where(on_ab, 0.0, t)
    at_c = (d6 >= 0) & (d5 <= d6)
    s, t = np.where(at_c, 0.0, s), np.where(at_c, 1.0, t)
    at_b = (d3 >= 0) & (d4 <= d3)
    s, t = np.where(at_b, 1.0, s), np.where(at_b, 0.0, t)
    at_a = (d1 <= 0) & (d2 <= 0)
    return np.where(at_a, 0.0, s), np.where(at_a, 0.0, t)


class _Triangles:
    """Per-triangle constants of the closest-point computation."""

    def __init__(self, tri):
        self.a = tri[:, 0]
        self.ab = tri[:, 1] - tri[:, 0]
        self.ac = tri[:, 2] - tri[:, 0]
        self.abab = np.einsum("ij,ij->i", self.ab, self.ab)
        self.acac = np.einsum("ij,ij->i", self.ac, self.ac)
        self.abac = np.einsum("ij,ij->i", self.ab, self.ac)

    def distances(self, p, idx):
        """|p_k - closest point of triangle idx_k|."""
        ab, ac = self.ab[idx], self.ac[idx]
        ap = p - self.a[idx]
        d1, d2 = np.einsum("ij,ij->i", ab, ap), np.einsum("ij,ij->i", ac, ap)
        s, t = _closest_params(d1, d2, self.abab[idx], self.acac[idx], self.abac[idx])
        r = ap - s[:, None] * ab - t[:, None] * ac
        return np.sqrt(np.einsum("ij,ij->i", r, r))


def closest_points_on_triangles(p, a, b, c):
    """Closest point of triangle (a, b, c) to p, row by row."""
    ab, ac, ap = b - a, c - a, p - a

    def dot(x, y):
        return np.einsum("ij,ij->i", x, y)

    s, t = _closest_params(dot(ab, ap), dot(ac, ap), dot(ab, ab), dot(ac, ac), dot(ab, ac))
    return a + s[:, None] * ab + t[:, None] * ac


def _expand_boxes(lo_idx, hi_idx):
    """For boxes of grid indices [lo, hi] (inclusive, (n, 3)), every (box, i, j, k) inside."""
    size = np.maximum(hi_idx - lo_idx + 1, 0)
    count = size.prod(axis=1)
    box = np.repeat(np.arange(len(size)), count)
    local = np.arange(int(count.sum())) - np.repeat(np.cumsum(count) - count, count)
    nj, nk = size[box, 1], size[box, 2]
    ijk = lo_idx[box] + np.stack([local // (nj * nk), (local // nk) % nj, local % nk], axis=1)
    return box, ijk


def unsigned_distance(origin, spacing, shape, vertices, triangles, band, chunk=4000):
    """Distance from each grid point to the surface, exact wherever it is below `band`.

    Near the surface every triangle visits the grid points within `band` of its bounding
    box, so each of them sees the triangle closest to it: exact.  Farther away, where only
    the optimizer's first steps look, cheaper upper bounds close to the distance: the
    nearest vertex up to MID_FIELD spacings, then the nearest such sample plus its value.
    """
    o, h, n = np.asarray(origin), np.asarray(spacing), np.asarray(shape)
    tri = vertices[triangles]
    axes = [o[k] + h[k] * np.arange(n[k]) for k in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    # Mid-field: the nearest vertex (a k-d tree query bounded to keep it cheap).
    d, _ = cKDTree(vertices).query(grid, k=1, distance_upper_bound=MID_FIELD * float(h.max()))
    del grid
    T = _Triangles(tri)
    for s in range(0, len(tri), chunk):
        t = tri[s:s + chunk]
        lo = np.clip(np.ceil((t.min(axis=1) - band - o) / h), 0, n).astype(np.int64)
        hi = np.clip(np.floor((t.max(axis=1) + band - o) / h), -1, n - 1).astype(np.int64)
        box, ijk = _expand_boxes(lo, hi)
        if len(box) == 0:
            continue
        dist = T.distances(o + ijk * h, box + s)
        flat = np.ravel_multi_index(ijk.T, shape)
        order = np.argsort(flat, kind="stable")
        fs = flat[order]
        first = np.flatnonzero(np.concatenate([[True], fs[1:] != fs[:-1]]))
        mins = np.minimum.reduceat(dist[order], first)
        d[fs[first]] = np.minimum(d[fs[first]], mins)
    d = d.reshape(shape)
    near = np.isfinite(d)
    if not near.all():
        # Far field: the distance to the nearest sample known so far plus its value (an upper
        # bound, close to the distance there); a Euclidean distance transform finds it.
        gap, idx = ndimage.distance_transform_edt(~near, sampling=h, return_indices=True)
        d = np.where(near, d, gap + d[tuple(idx)])
    return d


def drop_degenerate(vertices, triangles):
    """Triangles of zero area (marching cubes makes some) carry no surface and no crossing."""
    t = vertices[triangles]
    area = 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)
    return triangles[area > 1e-12 * max(float(area.max(initial=0.0)), 1e-300)]


def inside_by_ray_parity(origin, spacing, shape, vertices, triangles):
    """Bool grid: inside a closed surface, by the parity of its crossings with rays along +z."""
    h = np.asarray(spacing, dtype=float)
    o = np.asarray(origin, dtype=float)
    # Rays slightly off the grid columns, so that they never pass exactly through an edge of a
    # surface whose vertices lie on the grid (marching cubes).
    jitter = np.array([np.sqrt(2.0), np.sqrt(3.0)]) * 1e-4 * h[:2]
    tri = vertices[triangles]
    x, y, z = tri[..., 0], tri[..., 1], tri[..., 2]
    area2 = (x[:, 1] - x[:, 0]) * (y[:, 2] - y[:, 0]) - (x[:, 2] - x[:, 0]) * (y[:, 1] - y[:, 0])
    ok = np.abs(area2) > 1e-14 * np.max(np.abs(area2), initial=1.0)  # edge-on triangles are not crossed
    tri, area2 = tri[ok], area2[ok]
    x, y, z = tri[..., 0], tri[..., 1], tri[..., 2]
    i0 = np.clip(np.ceil((x.min(1) - o[0] - jitter[0]) / h[0]), 0, shape[0]).astype(np.int64)
    i1 = np.clip(np.floor((x.max(1) - o[0] - jitter[0]) / h[0]), -1, shape[0] - 1).astype(np.int64)
    j0 = np.clip(np.ceil((y.min(1) - o[1] - jitter[1]) / h[1]), 0, shape[1]).astype(np.int64)
    j1 = np.clip(np.floor((y.max(1) - o[1] - jitter[1]) / h[1]), -1, shape[1] - 1).astype(np.int64)
    ni, nj = np.maximum(i1 - i0 + 1, 0), np.maximum(j1 - j0 + 1, 0)
    count = ni * nj
    t = np.repeat(np.arange(len(tri)), count)
    local = np.arange(int(count.sum())) - np.repeat(np.cumsum(count) - count, count)
    ci = i0[t] + local // nj[t]
    cj = j0[t] + local % nj[t]
    px = o[0] + ci * h[0] + jitter[0]
    py = o[1] + cj * h[1] + jitter[1]
    # barycentric coordinates of the column in the projected triangle
    l1 = ((px - x[t, 0]) * (y[t, 2] - y[t, 0]) - (x[t, 2] - x[t, 0]) * (py - y[t, 0])) / area2[t]
    l2 = ((x[t, 1] - x[t, 0]) * (py - y[t, 0]) - (px - x[t, 0]) * (y[t, 1] - y[t, 0])) / area2[t]
    hit = (l1 >= 0) & (l2 >= 0) & (l1 + l2 <= 1)
    t, ci, cj, l1, l2 = t[hit], ci[hit], cj[hit], l1[hit], l2[hit]
    zh = z[t, 0] + l1 * (z[t, 1] - z[t, 0]) + l2 * (z[t, 2] - z[t, 0])
    k0 = np.ceil((zh - o[2]) / h[2]).astype(np.int64)  # first grid point above the crossing
    keep = k0 < shape[2]
    crossings = np.zeros(shape, dtype=np.int32)
    np.add.at(crossings, (ci[keep], cj[keep], np.maximum(k0[keep], 0)), 1)
    return (np.cumsum(crossings, axis=2) % 2) == 1


# Cubic B-spline weights and their derivatives for a fractional position f in [0, 1).
def _bspline_weights(f):
    f2, f3 = f * f, f * f * f
    w = np.stack([(1 - f) ** 3 / 6, (3 * f3 - 6 * f2 + 4) / 6, (-3 * f3 + 3 * f2 + 3 * f + 1) / 6, f3 / 6], -1)
    dw = np.stack([-(1 - f) ** 2 / 2, (3 * f2 - 4 * f) / 2, (-3 * f2 + 2 * f + 1) / 2, f2 / 2], -1)
    return w, dw


@dataclass
class DistanceMap:
    """Signed distance to a surface: samples on a grid and their cubic B-spline coefficients."""

    origin: np.ndarray  # (3,) mm, position of sample [0, 0, 0]
    spacing: np.ndarray  # (3,) mm
    values: np.ndarray  # (nx, ny, nz) signed distances at the grid points
    coefficients: np.ndarray = None  # padded by one on each side

    def __post_init__(self):
        if self.coefficients is None:
            c = ndimage.spline_filter(self.values, order=3, mode="mirror")
            self.coefficients = np.pad(c, 1, mode="reflect")  # scipy's 'mirror' extension
        # the coefficients flat, with the strides of the three axes and the flat offsets of a
        # 4x4x4 block: gathering by offsets takes half the time of a 3-D fancy index
        c = self.coefficients = np.ascontiguousarray(self.coefficients)
        self._strides = np.array(c.strides, dtype=np.int64) // c.itemsize
        a = np.arange(4)
        self._offsets = (a[:, None, None] * self._strides[0] + a[None, :, None] * self._strides[1]
                         + a[None, None, :] * self._strides[2]).ravel()

    @property
    def shape(self):
        return self.values.shape

    @property
    def upper(self):
        return self.origin + (np.array(self.shape) - 1) * self.spacing

    def __call__(self, points, gradient=True):
        """phi (m,) and, if asked, grad phi (m, 3) at points (m, 3) in mm."""
        p = np.atleast_2d(np.asarray(points, dtype=np.float64))
        pc = np.clip(p, self.origin, self.upper)
        t = (pc - self.origin) / self.spacing
        n = np.array(self.shape)
        i = np.clip(np.floor(t).astype(np.int64), 0, n - 2)
        f = t - i
        w, dw = _bspline_weights(f)  # (m, 3, 4)
        m = len(p)
        # the 4x4x4 coefficients around each point (that of sample i + a - 1 sits at padded
        # index i + a)
        flat = self.coefficients.reshape(-1)
        block = np.take(flat, (i @ self._strides)[:, None] + self._offsets).reshape(m, 16, 4)
        # contracted one axis at a time (z, then y, then x) by batched matrix products,
        # sharing the partial sums between the value and the three derivatives
        if not gradient:
            byz = np.matmul(np.matmul(block, w[:, 2, :, None]).reshape(m, 4, 4), w[:, 1, :, None])
            phi = np.matmul(w[:, 0, None, :], byz)[:, 0, 0]
        else:
            bz = np.matmul(block, np.stack([w[:, 2], dw[:, 2]], -1)).reshape(m, 4, 4, 2)
            vy = np.matmul(bz[..., 0], np.stack([w[:, 1], dw[:, 1]], -1))  # (m, 4, 2): with w_y, dw_y
            dz = np.matmul(bz[..., 1], w[:, 1, :, None])  # (m, 4, 1)
            xw = np.matmul(w[:, 0, None, :], np.concatenate([vy, dz], -1))[:, 0]  # phi, d/dy, d/dz
            phi = xw[:, 0]
            g = np.stack([np.matmul(dw[:, 0, None, :], vy[..., :1])[:, 0, 0], xw[:, 1], xw[:, 2]], axis=1)
            g /= self.spacing
        outside = np.any(p != pc, axis=1)
        if outside.any():
            # continuous extension: + distance to the box, whose gradient replaces the clamped axes
            delta = p[outside] - pc[outside]
            dist = np.linalg.norm(delta, axis=1)
            phi = phi.copy()
            phi[outside] += dist
            if gradient:
                clamped = delta != 0
                go = g[outside]
                go[clamped] = 0.0
                g[outside] = go + delta / dist[:, None]
        return (phi, g) if gradient else phi

    def closest_point_vectors(self, points):
        """Vector from each point to its closest point on the surface: -phi grad phi / |grad phi|."""
        phi, g = self(points)
        norm = np.maximum(np.linalg.norm(g, axis=1), 1e-12)
        return -(phi / norm)[:, None] * (g / norm[:, None])


def distance_map(vertices, triangles, spacing, margin):
    """The signed distance map of a closed surface on a grid covering it plus a margin (mm)."""
    h = np.broadcast_to(np.asarray(spacing, dtype=float), (3,)).copy()
    vertices = np.asarray(vertices, dtype=np.float64)
    triangles = drop_degenerate(vertices, np.asarray(triangles))
    lo = vertices.min(axis=0) - margin
    hi = vertices.max(axis=0) + margin
    shape = tuple(int(s) for s in np.ceil((hi - lo) / h).astype(int) + 1)
    d = unsigned_distance(lo, h, shape, vertices, triangles, band=BAND * float(h.max()))
    inside = inside_by_ray_parity(lo, h, shape, vertices, triangles)
    values = np.where(inside, -d, d)
    return DistanceMap(lo, h, values)
