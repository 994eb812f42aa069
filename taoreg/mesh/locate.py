"""Point location in tetrahedral meshes: which tetrahedron holds a point, and its barycentric
coordinates there.

A uniform grid of buckets covers the mesh.  A tetrahedron is listed in every bucket that
its bounding box overlaps, less the buckets that a plane test shows to be clear of it, so a
query only tests the few tetrahedra of its own bucket.  Membership is decided on the
barycentric coordinates with a tolerance: a point of a tetrahedron is always found,
whatever bucket boundaries, faces or nodes it lies on.
"""
import numpy as np

# The largest eps of locate() for which a point with all barycentric coordinates >= -eps is
# guaranteed to be found: bounding boxes and the bucket plane test are widened by it.
MAX_EPS = 1e-6
# Query-tetrahedron pairs tested at once (the buffers take ~160 bytes a pair).
PAIRS = 1 << 19
# Queries handled at once.
QUERIES = 1 << 18
# Bucket size: the median largest extent of a tetrahedron's bounding box over this.
BUCKETS_PER_TET = 3.0


def _affine_maps(points, tets):
    """Per-tetrahedron affine maps, (12, m): l_{c+1}(q) = sum_j a[3j+c] q_j + a[9+c], c < 3.

    With E the rows x1-x0, x2-x0, x3-x0, q - x0 = l @ E, so l = (q - x0) @ inv(E); the
    columns of inv(E) are cross products of the rows over det E.  Degenerate tetrahedra get
    NaN maps, which fail every inside test.  Rows are per coefficient so that gathers and
    arithmetic over many pairs run on contiguous arrays.
    """
    x0 = points[tets[:, 0]]
    e = points[tets[:, 1:]] - x0[:, None, :]
    c = np.stack([np.cross(e[:, 1], e[:, 2]), np.cross(e[:, 2], e[:, 0]),
                  np.cross(e[:, 0], e[:, 1])], axis=2)  # inv(E) * det: (m, row j, column c)
    det = np.einsum("ij,ij->i", e[:, 0], c[:, :, 0])
    scale = np.max(np.abs(e), axis=(1, 2), initial=0.0) ** 3
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where((np.abs(det) > 1e-14 * scale)[:, None, None], c / det[:, None, None], np.nan)
    a = np.empty((12, len(tets)))
    a[:9] = inv.reshape(-1, 9).T
    a[9:] = -np.einsum("ij,ijk->ki", x0, inv)
    return a


def _barycentric(a, p, out, tmp):
    """Barycentric coordinates (4, k) of points p (3, k) under maps a (12, k), into out."""
    for c in range(3):
        lam = out[c + 1]
        np.multiply(a[c], p[0], out=lam)
        for j in (1, 2):
            np.multiply(a[3 * j + c], p[j], out=tmp)
            lam += tmp
        lam += a[9 + c]
    np.subtract(1.0, out[1], out=out[0])
    out[0] -= out[2]
    out[0] -= out[3]
    return out


class TetLocator:
    """Locate points in the tetrahedra `tets` (m, 4) over the nodes `points` (n, 3): a uniform
    grid of buckets listing the tetrahedra that may hold a point of it, built once."""

    def __init__(self, points, tets):
        self.points = np.ascontiguousarray(points, dtype=np.float64)
        self.tets = np.ascontiguousarray(tets, dtype=np.int64)
        if self.points.ndim != 2 or self.points.shape[1] != 3:
            raise ValueError(f"points must have shape (n, 3), got {self.points.shape}")
        if self.tets.ndim != 2 or self.tets.shape[1] != 4:
            raise ValueError(f"tets must have shape (m, 4), got {self.tets.shape}")
        self._affine = _affine_maps(self.points, self.tets)
        self._build()

    def _build(self):
        """The bucket grid and each bucket's list of tetrahedra (start, bucket_tets: CSR)."""
        m = len(self.tets)
        if m == 0:
            self.origin, self.h, self.shape = np.zeros(3), 1.0, np.ones(3, dtype=np.int64)
            self.start = np.zeros(2, dtype=np.int64)
            self.bucket_tets = np.zeros(0, dtype=np.int64)
            return
        self.origin, self.h, self.shape, ilo, dims = _bucket_grid(self.points, self.tets)
        table = _row_tests(self._affine, ilo, dims, self.origin, self.h)
        bucket, owner = _bucket_pairs(table, dims[:, 1] * dims[:, 2], self.shape)
        key = bucket * m
        key += owner
        del owner
        nb = int(np.prod(self.shape))
        self.start = np.zeros(nb + 1, dtype=np.int64)
        np.cumsum(np.bincount(bucket, minlength=nb), out=self.start[1:])
        del bucket
        # Sorting the keys bucket * m + tet (unique) lists each bucket's tetrahedra in order.
        key.sort(kind="stable")
        self.bucket_tets = key % m

    def _buckets(self, q):
        """Flat bucket of each query, -1 outside the grid (or for non-finite queries)."""
        with np.errstate(invalid="ignore"):
            g = np.floor((q - self.origin) / self.h)
            ok = np.all((g >= 0) & (g < self.shape), axis=1)
        g = np.where(ok[:, None], g, 0).astype(np.int64)
        b = (g[:, 2] * self.shape[1] + g[:, 1]) * self.shape[0] + g[:, 0]
        return np.where(ok, b, -1)

    def locate(self, queries, eps=1e-10):
        """Tetrahedron holding each query point and the point's barycentric coordinates there.

        Returns cell (q,) int64, -1 for points outside every tetrahedron, and bary (q, 4)
        (zeros for points outside).  A point is inside when all its barycentric coordinates
        are >= -eps (they are scale-free, so eps is relative to the tetrahedron's size; at
        most MAX_EPS).  Of several tetrahedra holding a point (on shared faces, edges, nodes)
        the one with the largest minimum barycentric coordinate is chosen, the lowest index
        on ties.
        """
        if not 0 <= eps <= MAX_EPS:
            raise ValueError(f"eps must be in [0, {MAX_EPS}], got {eps}")
        q = np.ascontiguousarray(queries, dtype=np.float64).reshape(-1, 3)
        n = len(q)
        cell = np.full(n, -1, dtype=np.int64)
        bary = np.zeros((n, 4))
        if n == 0 or len(self.tets) == 0:
            return cell, bary
        buf = {}
        for s in range(0, n, QUERIES):
            e = min(s + QUERIES, n)
            b = self._buckets(q[s:e])
            # Queries of one bucket test the same tetrahedra: grouped, the gathers hit cache.
            order = np.argsort(b)
            b = b[order]
            cnt = np.zeros(e - s, dtype=np.int64)
            inside = b >= 0
            cnt[inside] = self.start[b[inside] + 1] - self.start[b[inside]]
            csum = np.cumsum(cnt)
            qt = np.ascontiguousarray(q[s:e][order].T)
            c_out = np.full(e - s, -1, dtype=np.int64)
            b_out = np.zeros((e - s, 4))
            # Pieces of at most PAIRS pairs, or a single query whose bucket holds more.
            a = 0
            while a < e - s:
                base = csum[a - 1] if a else 0
                z = max(int(np.searchsorted(csum, base + PAIRS, side="right")), a + 1)
                self._locate_piece(qt[:, a:z], b[a:z], cnt[a:z], eps, c_out[a:z], b_out[a:z], buf)
                a = z
            cell[s + order] = c_out
            bary[s + order] = b_out
        return cell, bary

    def _locate_piece(self, q, b, cnt, eps, cell, bary, buf):
        total = int(cnt.sum())
        if total == 0:
            return
        if buf.get("n", 0) < total:
            size = max(total, PAIRS)
            buf.update(n=size, a=np.empty((12, size)), p=np.empty((3, size)),
                       l=np.empty((4, size)), t=np.empty(size))
        qid = np.repeat(np.arange(q.shape[1]), cnt)
        first = np.repeat(self.start[np.maximum(b, 0)] - (np.cumsum(cnt) - cnt), cnt)
        tet = self.bucket_tets[first + np.arange(total)]
        a, p = buf["a"][:, :total], buf["p"][:, :total]
        for k in range(12):
            self._affine[k].take(tet, out=a[k], mode="clip")
        for k in range(3):
            q[k].take(qid, out=p[k], mode="clip")
        lam = _barycentric(a, p, buf["l"][:, :total], buf["t"][:total])
        low = np.minimum(lam[0], lam[1])
        np.minimum(low, lam[2], out=low)
        np.minimum(low, lam[3], out=low)
        with np.errstate(invalid="ignore"):
            sel = np.flatnonzero(low >= -eps)
        if len(sel) == 0:
            return
        # Pairs come grouped by query: per group, the largest minimum coordinate, then the
        # lowest tetrahedron index among those reaching it (indices are unique in a group).
        qs, ls, ts = qid[sel], low[sel], tet[sel]
        starts = np.flatnonzero(np.concatenate(([True], qs[1:] != qs[:-1])))
        sizes = np.diff(np.append(starts, len(sel)))
        top = ls == np.repeat(np.maximum.reduceat(ls, starts), sizes)
        ts_top = np.where(top, ts, len(self.tets))
        best = sel[top & (ts_top == np.repeat(np.minimum.reduceat(ts_top, starts), sizes))]
        rows = qid[best]
        cell[rows] = tet[best]
        bary[rows] = lam[:, best].T

    def interpolate(self, values, cell, bary, fill=np.nan):
        """Values (n, k) or (n,) at the nodes, interpolated linearly at located points:
        (q, k) or (q,), `fill` where cell is -1."""
        v = np.asarray(values, dtype=np.float64)
        flat = v.ndim == 1
        v = v.reshape(len(v), -1)
        cell = np.asarray(cell)
        out = np.full((len(cell), v.shape[1]), fill, dtype=np.float64)
        for s in range(0, len(cell), QUERIES):
            c = cell[s:s + QUERIES]
            inside = np.flatnonzero(c >= 0)
            if len(inside) == 0:
                continue
            nodes = self.tets[c[inside]]
            w = bary[s:s + QUERIES][inside]
            acc = w[:, 0:1] * v[nodes[:, 0]]
            for a in range(1, 4):
                acc += w[:, a:a + 1] * v[nodes[:, a]]
            out[s + inside] = acc
        return out[:, 0] if flat else out


def _bucket_grid(points, tets):
    """The bucket grid over the tetrahedra's padded bounding boxes: (origin, bucket size h,
    shape (3,), each box's first bucket index ilo (m, 3) and extent in buckets dims (m, 3))."""
    m = len(tets)
    x = points[tets]
    lo, hi = x.min(axis=1), x.max(axis=1)
    del x
    # A point with barycentric coordinates >= -eps is within 3 eps of the extent of the box.
    pad = 4 * MAX_EPS * (hi - lo).max(axis=1, keepdims=True)
    lo -= pad
    hi += pad
    origin = lo.min(axis=0)
    span = np.maximum(hi.max(axis=0) - origin, 1e-300)
    # Buckets of a fraction of the typical tetrahedron size: after the plane test each
    # holds a few tetrahedra.  Grown when a mesh of very uneven sizes would need too many
    # buckets or rows.
    h = float(np.median((hi - lo).max(axis=1))) / BUCKETS_PER_TET
    h = max(h, float(span.max()) * 1e-6)
    while True:
        shape = np.floor(span / h).astype(np.int64) + 1
        ilo = np.minimum(((lo - origin) / h).astype(np.int64), shape - 1)
        dims = np.minimum(((hi - origin) / h).astype(np.int64), shape - 1) - ilo + 1
        rows = dims[:, 1] * dims[:, 2]
        if ((rows.sum() <= 40 * m and np.prod(dims, axis=1).sum() <= 200 * m
             and np.prod(shape) <= 8 * m + 1000) or np.all(shape == 1)):
            return origin, h, shape, ilo, dims
        h *= 1.25


def _row_tests(affine, ilo, dims, origin, h):
    """(21, m) per tetrahedron: the first and last bucket index along x of its box, the first
    y and z indices, the box's extent in y, and for each of its four planes the coefficients
    of the test of a bucket row (alpha0, GY, GZ, -beta; see below)."""
    m = affine.shape[1]
    # Plane p of a tetrahedron, at the centre c of a bucket: l_p(c) = g_p . c + d_p, with
    # g_0 = -(g_1 + g_2 + g_3), d_0 = 1 - (d_1 + d_2 + d_3).  Over the bucket l_p varies
    # by at most h/2 |g_p|_1 about l_p(c); when l_p(c) + h/2 |g_p|_1 < 0 the bucket is
    # clear of the tetrahedron.  The margin 2 MAX_EPS keeps every bucket holding a point
    # with l_p >= -eps, whatever the rounding.
    g = np.empty((4, 3, m))
    g[1:] = affine[:9].reshape(3, 3, m).transpose(1, 0, 2)  # (plane c + 1, axis j, tet)
    g[0] = -g[1:].sum(axis=0)
    d = np.empty((4, m))
    d[1:] = affine[9:]
    d[0] = 1.0 - affine[9:].sum(axis=0)
    d += 0.5 * h * np.abs(g).sum(axis=1) + 2 * MAX_EPS
    # Each row of buckets (fixed j, k) of a tetrahedron's box is cut to the interval of i
    # that passes all four tests.  With the bucket centre at origin + (i + 1/2, j + 1/2,
    # k + 1/2) h, a test is alpha + beta i >= 0, alpha = D + GY j + GZ k: i >= -alpha/beta when
    # beta > 0, i <= -alpha/beta when beta < 0.  A zero beta is sorted by its sign bit,
    # and alpha / (-beta) is then +-inf, which bounds the row to nothing (alpha < 0) or
    # not at all, or NaN for alpha = 0, which fmax/fmin ignore, as they ignore the NaN of
    # a degenerate tetrahedron.
    table = np.empty((21, m))
    table[0] = ilo[:, 0]
    table[1] = ilo[:, 0] + dims[:, 0] - 1
    table[2] = ilo[:, 1]
    table[3] = ilo[:, 2]
    table[4] = dims[:, 1]
    centre0 = origin + 0.5 * h
    for p in range(4):
        table[5 + 4 * p] = d[p] + g[p].T @ centre0
        table[6 + 4 * p] = g[p, 1] * h
        table[7 + 4 * p] = g[p, 2] * h
        table[8 + 4 * p] = -(g[p, 0] * h)
    return table


def _bucket_pairs(table, rows, shape):
    """Every (flat bucket, tetrahedron) pair that passes the row tests, in pieces of at most
    PAIRS rows: (buckets, tetrahedra), both (pairs,) int64."""
    m = table.shape[1]
    rsum = np.cumsum(rows)
    size = max(min(int(rsum[-1]), PAIRS), int(rows.max()))
    col, tmp = np.empty((21, size)), np.empty((3, size))
    buckets, owners = [], []
    t0 = 0
    while t0 < m:
        t1 = int(np.searchsorted(rsum, (rsum[t0 - 1] if t0 else 0) + size, side="right"))
        t1 = min(max(t1, t0 + 1), m)
        cnt = rows[t0:t1]
        total = int(cnt.sum())
        tet = np.repeat(np.arange(t0, t1, dtype=np.int64), cnt)
        c = col[:, :total]
        for q in range(21):
            table[q].take(tet, out=c[q], mode="clip")
        r = np.arange(total, dtype=np.int64) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        dy = c[4].astype(np.int64)
        j = c[2].astype(np.int64) + r % dy
        k = c[3].astype(np.int64) + r // dy
        del r, dy
        jf, kf, alpha = tmp[0, :total], tmp[1, :total], tmp[2, :total]
        np.copyto(jf, j)
        np.copyto(kf, k)
        first, last = c[0], c[1]
        with np.errstate(divide="ignore", invalid="ignore"):
            for p in range(4):
                np.multiply(c[6 + 4 * p], jf, out=alpha)
                alpha += c[5 + 4 * p]
                np.multiply(c[7 + 4 * p], kf, out=c[7 + 4 * p])
                alpha += c[7 + 4 * p]
                nbeta = c[8 + 4 * p]
                lower = np.signbit(nbeta)
                np.divide(alpha, nbeta, out=alpha)
                np.fmax(first, np.ceil(np.where(lower, alpha, -np.inf)), out=first)
                np.fmin(last, np.floor(np.where(lower, np.inf, alpha)), out=last)
        n = np.maximum(last - first + 1, 0).astype(np.int64)
        first[n == 0] = 0  # may be +inf
        tot = int(n.sum())
        off = np.arange(tot, dtype=np.int64) - np.repeat(np.cumsum(n) - n, n)
        base = (k * shape[1] + j) * shape[0] + first.astype(np.int64)
        buckets.append(np.repeat(base, n) + off)
        owners.append(np.repeat(tet, n))
        t0 = t1
    return np.concatenate(buckets), np.concatenate(owners)
