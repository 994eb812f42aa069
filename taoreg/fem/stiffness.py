"""The stiffness matrix K(E, nu) = sum_r E_r K_r(nu_r) as a PETSc AIJ matrix (block size 3).

    K_r(nu) = l(nu) K_lambda,r + m(nu) K_mu,r,   l = nu / ((1 + nu)(1 - 2 nu)),  m = 1 / (2 (1 + nu))

(K_lambda,r and K_mu,r: region r's matrices of unit lambda and unit mu; element.lame_per_E).
So K is linear in E_r, and dK/dnu_r = E_r (l' K_lambda,r + m' K_mu,r).  Only the regions
whose Poisson ratio may change (`split`) keep their two parts, which costs two more arrays
of their stored values.

Element matrices are computed once, with unit Young's modulus and each region's Poisson
ratio, and summed per region into stored values aligned with the owned rows of K.  A new E
only adds (E_new,r - E_old,r) K_r for the regions whose E changed into the same
preallocated matrix: no element matrix is recomputed and nothing is reallocated, and
dK/dE_r = K_r exactly.  In an E phase only the organs' moduli change, and the organs are
small next to the tissue, so a new E costs a fraction of a full assembly (README).  On one
rank the matrix is made on the value array itself (no copy into PETSc).

Each rank computes only its own elements.  Their contributions to rows owned by other
ranks are sent to the owners once, during set-up.

Dirichlet (fixed) nodes are imposed symmetrically, as MatZeroRowsColumns would do, but
once, on the stored values: the rows and columns of fixed dofs are zeroed except the
diagonal, which keeps its stiffness.  So K stays symmetric positive definite, K(E) stays
linear in E, and u = 0 at fixed dofs whenever the right-hand side is 0 there.
"""
import numpy as np
from petsc4py import PETSc
from scipy.sparse import bsr_matrix

from . import element

CHUNK = 20000  # elements per batch of the assembly (block bookkeeping)
KERNEL_CHUNK = 1000  # elements per batch of the element kernel (its temporaries stay in cache)
UPDATE_BATCH = 1 << 16  # stored blocks per batch of an update of K for a new E


def element_blocks(X, lam, mu):
    """The 16 3x3 blocks of each element matrix, as (n, 16, 9): block (a, b) at 4a + b."""
    n = len(X)
    out = np.empty((n, 16, 9))
    for s in range(0, n, KERNEL_CHUNK):
        e = slice(s, s + KERNEL_CHUNK)
        G, V = element.shape_gradients(X[e])
        out[e] = element.stiffness_blocks(G, V, lam[e], mu[e]).reshape(-1, 16, 9)
    return out


def _block_rows_cols(tets_global):
    a = np.repeat(np.arange(4), 4)
    b = np.tile(np.arange(4), 4)
    return tets_global[:, a], tets_global[:, b]


def _sum_by_key(keys, vals):
    """Sum the rows of vals with equal keys; returns the unique keys and the sums."""
    order = np.argsort(keys, kind="stable")
    ks = keys[order]
    first = np.flatnonzero(np.concatenate([[True], ks[1:] != ks[:-1]]))
    return ks[first], np.add.reduceat(vals[order], first, axis=0)


class Stiffness:
    """Owner of K: stored per-region values, the PETSc Mat, and products with dK/dE_r."""

    def __init__(self, lm, poisson, fixed, prefix="elast_", split=()):
        """lm: LocalMesh; poisson: Poisson ratio per entry of lm.labels; fixed: global bool per
        node; split: indices into lm.labels of the regions whose Poisson ratio may change
        (set_moduli), which keep K_lambda,r and K_mu,r apart (collective: the same on every rank)."""
        self.lm = lm
        self.labels = lm.labels
        self.nreg = len(self.labels)
        N = lm.n_nodes
        indptr, indices = lm.pattern_indptr, lm.pattern_indices
        self.nnzb = len(indices)
        self.block_row = np.repeat(np.arange(lm.n_owned), np.diff(indptr))  # local owned row
        self._keys = self.block_row * N + indices  # sorted: rows ascending, columns sorted
        self._row_start = indptr[:-1]
        self._row_len = np.diff(indptr)

        gl = lm.l2g[lm.tets]  # global node numbers of the local elements
        rid = np.searchsorted(self.labels, lm.regions)
        nu = np.asarray(poisson, dtype=np.float64)[rid]
        lam, mu = element.lame(1.0, nu)
        received = self._exchange(gl, rid, lam, mu)
        self._dirichlet_masks(fixed)
        self.region_pos, self.region_vals = self._region_blocks(gl, rid, lam, mu, received)
        self.nu = np.asarray(poisson, dtype=np.float64).copy()
        self.split = tuple(sorted(int(r) for r in split))
        self.part_vals = self._parts(gl, rid)
        self.mat = self._matrix(indptr, indices, prefix)
        self.E = None
        self._spos = {}  # scalar positions of the regions whose E has changed (kept for the next change)
        self._col_scatter = None
        self._region_mats = {}  # (r, part) -> BSR view of K_r, K_lambda,r or K_mu,r, made on first use

    # ---------------------------------------------------------------- set-up helpers
    def _dirichlet_masks(self, fixed):
        """Which stored blocks a fixed node zeroes: the blocks coupling it to another node
        (_zero_block), and the off-diagonal entries of its diagonal block (_fixed_diag)."""
        lm = self.lm
        rows_g = self.block_row + lm.lo
        frow, fcol = fixed[rows_g], fixed[lm.pattern_indices]
        diag = rows_g == lm.pattern_indices
        self._zero_block = (frow | fcol) & ~diag
        self._fixed_diag = frow & diag
        self.fixed_owned = fixed[lm.lo:lm.hi].copy()

    def _parts(self, gl, rid):
        """{r: (K_lambda,r, K_mu,r)} of the split regions, at the positions of region_pos[r]."""
        parts = {}
        if not self.split:
            return parts
        one, zero = np.ones(len(rid)), np.zeros(len(rid))
        got = []
        for lam, mu in ((one, zero), (zero, one)):
            pos, vals = self._region_blocks(gl, rid, lam, mu, self._exchange(gl, rid, lam, mu), self.split)
            for r, p in zip(self.split, pos):
                assert np.array_equal(p, self.region_pos[r])  # the same elements touch the same blocks
            got.append(vals)
        return {r: (kl, km) for r, kl, km in zip(self.split, *got)}

    def _region_blocks(self, gl, rid, lam, mu, received, regions=None):
        """For each region r (of `regions`, default all): the positions in the block pattern
        of the blocks its elements touch, and their summed values of K_r (unit E, the
        Dirichlet rows and columns zeroed)."""
        lm = self.lm
        N, lo, hi = lm.n_nodes, lm.lo, lm.hi
        positions, values = [], []
        acc = np.zeros((self.nnzb, 9))
        touched = np.zeros(self.nnzb, dtype=bool)
        rk, rv = received
        for r in range(self.nreg) if regions is None else regions:
            acc[:] = 0.0
            touched[:] = False
            for sel in _chunks(np.flatnonzero(rid == r)):
                rows, cols = _block_rows_cols(gl[sel])
                blocks = element_blocks(lm.coords[lm.tets[sel]], lam[sel], mu[sel])
                own = (rows >= lo) & (rows < hi)
                pos = np.searchsorted(self._keys, (rows[own] - lo) * N + cols[own])
                upos, sums = _sum_by_key(pos, blocks[own])
                acc[upos] += sums
                touched[upos] = True
            here = (rk % self.nreg) == r
            if here.any():
                rc = rk[here] // self.nreg
                pos = np.searchsorted(self._keys, (rc // N - lo) * N + rc % N)
                acc[pos] += rv[here]
                touched[pos] = True
            acc[self._zero_block] = 0.0
            acc[np.ix_(self._fixed_diag, [1, 2, 3, 5, 6, 7])] = 0.0
            pos = np.flatnonzero(touched)
            positions.append(pos)
            values.append(acc[pos].copy())
        return positions, values

    def _matrix(self, indptr, indices, prefix):
        """The PETSc matrix, preallocated exactly with the scalar CSR of the owned rows."""
        lm = self.lm
        self.indptr, self.indices = self._scalar_pattern(indptr, indices)
        self.values = np.zeros(len(self.indices))
        n = 3 * lm.n_owned
        sizes = ((n, 3 * lm.n_nodes), (n, 3 * lm.n_nodes))
        self._shared = lm.comm.size == 1
        if self._shared:
            # PETSc's SeqAIJ uses these arrays as they are: writing self.values writes K
            mat = PETSc.Mat().createAIJWithArrays(sizes, csr=(self.indptr, self.indices, self.values),
                                                  comm=PETSc.COMM_WORLD)
            mat.setBlockSize(3)  # petsc4py 3.18 does not pass bsize on for arrays
        else:
            mat = PETSc.Mat().createAIJ(size=sizes, bsize=3, csr=(self.indptr, self.indices), comm=PETSc.COMM_WORLD)
        mat.setOptionsPrefix(prefix)
        for opt in ("NEW_NONZERO_ALLOCATION_ERR", "NO_OFF_PROC_ENTRIES", "SYMMETRIC",
                    "SYMMETRY_ETERNAL", "SPD"):
            mat.setOption(getattr(PETSc.Mat.Option, opt), True)
        return mat

    def _exchange(self, gl, rid, lam, mu):
        """Send the contributions of local elements to rows owned by other ranks; receive ours."""
        lm, comm = self.lm, self.lm.comm
        N, lo, hi = lm.n_nodes, lm.lo, lm.hi
        empty = (np.zeros(0, dtype=np.int64), np.zeros((0, 9)))
        if comm.size == 1:
            return empty
        keys, vals = [], []
        foreign = np.flatnonzero(np.any((gl < lo) | (gl >= hi), axis=1))
        for sel in _chunks(foreign):
            rows, cols = _block_rows_cols(gl[sel])
            blocks = element_blocks(lm.coords[lm.tets[sel]], lam[sel], mu[sel])
            out = (rows < lo) | (rows >= hi)
            r = np.broadcast_to(rid[sel][:, None], rows.shape)[out]
            keys.append((rows[out] * N + cols[out]) * self.nreg + r)
            vals.append(blocks[out])
        if keys:
            k, v = _sum_by_key(np.concatenate(keys), np.concatenate(vals))
        else:
            k, v = empty
        dest = lm.owner_of(k // self.nreg // N)
        sends = [(k[dest == p], v[dest == p]) for p in range(comm.size)]
        recv = comm.alltoall(sends)
        return (np.concatenate([x[0] for x in recv]), np.concatenate([x[1] for x in recv]))

    def _scalar_pattern(self, indptr, indices):
        nown = len(indptr) - 1
        ln = np.diff(indptr)
        rowlen = np.repeat(3 * ln, 3)  # each block row gives 3 scalar rows of 3 * len entries
        sptr = np.concatenate([[0], np.cumsum(rowlen)]).astype(PETSc.IntType)
        # columns of scalar row 3I+i: 3J+j for J in block row I, j = 0..2 (the same for every i)
        cols_block_row = (3 * indices[:, None] + np.arange(3)).reshape(-1)
        starts3 = 3 * indptr
        sidx = np.empty(sptr[-1], dtype=PETSc.IntType)
        for i in range(3):
            # scalar row 3I+i starts at 9*indptr[I] + 3*len_I*i
            dst = _ranges(9 * indptr[:-1] + 3 * ln * i, 3 * ln)
            src = _ranges(starts3[:-1], 3 * ln)
            sidx[dst] = cols_block_row[src]
        assert nown == 0 or sidx.max() < 3 * self.lm.n_nodes
        return sptr, sidx

    def scalar_positions(self, pos):
        """Positions in the scalar CSR values of the 9 entries (i, j) of each block position."""
        row = self.block_row[pos]
        start, ln = self._row_start[row], self._row_len[row]
        base = 9 * start + 3 * (pos - start)
        i = np.arange(3)[:, None]
        j = np.arange(3)[None, :]
        return (base[:, None, None] + 3 * ln[:, None, None] * i + j).reshape(len(pos), 9)

    def _changing_positions(self, r):
        """scalar_positions of region r, kept once its E has changed (in 32 bits when they fit):
        a region whose E changes once (an organ's) changes again at the next evaluation."""
        p = self._spos.get(r)
        if p is None:
            p = self.scalar_positions(self.region_pos[r])
            if len(self.values) < 2 ** 31:
                p = p.astype(np.int32)
            self._spos[r] = p
        return p

    # ---------------------------------------------------------------- K(E, nu)
    def set_E(self, E):
        """Write K(E) = sum_r E_r K_r into the matrix; E has one entry per label in self.labels."""
        return self.set_moduli(E)

    def set_moduli(self, E, nu=None):
        """Write K(E, nu) into the matrix: E (and nu, None: unchanged) one entry per label.
        Only regions whose E or nu changed are updated; nu may change in split regions only."""
        E = np.asarray(E, dtype=np.float64).copy()
        nu = self.nu.copy() if nu is None else np.asarray(nu, dtype=np.float64).copy()
        if self.E is not None and np.array_equal(E, self.E) and np.array_equal(nu, self.nu):
            return False  # unchanged: keep the matrix state, so the preconditioner is reused
        moved = np.flatnonzero(nu != self.nu)
        if any(r not in self.part_vals for r in moved):
            raise ValueError(f"the Poisson ratio of region(s) {self.labels[moved].tolist()} cannot change: "
                             f"they were not split (Stiffness(split=...))")
        first = self.E is None
        old = np.zeros_like(E) if first else self.E
        if first:
            self.values[:] = 0.0
        for r in np.flatnonzero((E != old) | (nu != self.nu)):
            vals = self.region_vals[r]
            new_parts = None
            if nu[r] != self.nu[r]:
                l, m = element.lame_per_E(nu[r])[:2]
                new_parts = (l, m) + self.part_vals[r]
            # in batches: the temporaries of a whole region (the tissue's are the size of K)
            # would stay resident, as loading PETSc loads SuperLU_DIST, whose library
            # constructor turns off glibc's mmap and heap trimming for the whole process
            for b in _slices(len(vals), UPDATE_BATCH):
                # the first assembly touches every region once: its positions are not kept
                pos = self.scalar_positions(self.region_pos[r][b]) if first else self._changing_positions(r)[b]
                if new_parts is None:
                    self.values[pos] += (E[r] - old[r]) * vals[b]
                else:
                    l, m, Kl, Km = new_parts
                    new = l * Kl[b] + m * Km[b]
                    self.values[pos] += E[r] * new - old[r] * vals[b]
                    vals[b] = new  # in place: the BSR view of K_r sees it
        if not self._shared:
            self.mat.setValuesCSR(self.indptr, self.indices, self.values, PETSc.InsertMode.INSERT_VALUES)
        self.mat.assemble()  # which also tells the preconditioner that K changed
        self.E, self.nu = E, nu
        return True

    @property
    def coefficients(self):
        """K as sum_p c_p K_p over parts that are all positive semi-definite: (E l(nu), E m(nu))
        per region, the coefficients by which a lagged factor decides whether it still serves
        (solver.refactor_needed; nu >= 0, so l >= 0)."""
        l, m = element.lame_per_E(self.nu)[:2]
        return np.concatenate([self.E * l, self.E * m])

    # ---------------------------------------------------------------- products with K_r = dK/dE_r
    def _columns(self):
        """Scatter of the dofs this rank's rows couple to (owned and ghost), made on first use."""
        if self._col_scatter is None:
            nodes = np.unique(self.lm.pattern_indices)
            dofs = (3 * nodes[:, None] + np.arange(3)).ravel().astype(PETSc.IntType)
            iset = PETSc.IS().createGeneral(dofs, comm=PETSc.COMM_SELF)
            self._col_vec = PETSc.Vec().createSeq(len(dofs), comm=PETSc.COMM_SELF)
            template = self.mat.createVecRight()
            self._col_scatter = PETSc.Scatter().create(template, iset, self._col_vec, None)
            template.destroy()
            iset.destroy()
            self._col_of_pos = np.searchsorted(nodes, self.lm.pattern_indices)
        return self._col_scatter

    def _region_matrix(self, r, part="K"):
        """K_r's (part "K"), K_lambda,r's ("lambda") or K_mu,r's ("mu") owned rows against the
        scattered columns, as a scipy BSR matrix made on first use.  Its blocks are the
        stored values themselves, not a copy: a region's stored positions are in the
        block-CSR order of the pattern (rows ascending, columns sorted), so they are already
        BSR data.  scipy's block products are compiled loops, several times faster than
        gathering the columns per block in numpy (README)."""
        A = self._region_mats.get((r, part))
        if A is None:
            self._columns()
            pos = self.region_pos[r]
            vals = self.region_vals[r] if part == "K" else self.part_vals[r][0 if part == "lambda" else 1]
            indptr = np.zeros(self.lm.n_owned + 1, dtype=np.int64)
            np.cumsum(np.bincount(self.block_row[pos], minlength=self.lm.n_owned), out=indptr[1:])
            A = bsr_matrix((vals.reshape(-1, 3, 3), self._col_of_pos[pos], indptr),
                           shape=(3 * self.lm.n_owned, self._col_vec.getSize()), copy=False)
            self._region_mats[(r, part)] = A
        return A

    def _derivative(self, entry, uc):
        """(dK/dtheta) u on the owned rows for entry (r, "E") or (r, "nu"), u's columns uc."""
        r, kind = entry
        if kind == "E":
            return self._region_matrix(r) @ uc
        _, _, dl, dm = element.lame_per_E(self.nu[r])
        return self.E[r] * (dl * (self._region_matrix(r, "lambda") @ uc) + dm * (self._region_matrix(r, "mu") @ uc))

    def derivative_products(self, lam, u, entries):
        """[lam^T (dK/dtheta) u for theta in entries]: (r, "E") for E_r, (r, "nu") for nu_r
        (collective)."""
        uc = self.column_values(u).reshape(-1)
        la = lam.getArray(readonly=True)
        out = np.array([la @ self._derivative(e, uc) for e in entries])
        return self.lm.comm.allreduce(out)

    def derivative_apply(self, entry, u, out):
        """out = (dK/dtheta) u for entry (r, "E") or (r, "nu") (collective)."""
        uc = self.column_values(u).reshape(-1)
        out.getArray()[:] = self._derivative(entry, uc)
        return out

    def column_values(self, vec):
        """(k, 3) values of a distributed dof Vec at every node this rank's rows couple to."""
        sc = self._columns()
        sc.scatter(vec, self._col_vec, PETSc.InsertMode.INSERT_VALUES, PETSc.ScatterMode.FORWARD)
        return self._col_vec.getArray(readonly=True).reshape(-1, 3)

    def region_products(self, lam, u, regions=None):
        """[lam^T K_r u for r in regions (default all)]: the derivatives of lam^T K(E) u in E
        (collective).  Only the estimated regions are asked for: the tissue, the largest, is not."""
        regions = range(self.nreg) if regions is None else regions
        return self.derivative_products(lam, u, [(r, "E") for r in regions])

    def region_apply(self, r, u, out):
        """out = K_r u (collective)."""
        return self.derivative_apply((r, "E"), u, out)

    def destroy(self):
        if self._col_scatter is not None:
            self._col_scatter.destroy()
            self._col_vec.destroy()
        self.mat.destroy()


def _slices(n, size):
    for s in range(0, n, size):
        yield slice(s, s + size)


def _chunks(idx, size=CHUNK):
    for s in _slices(len(idx), size):
        yield idx[s]


def _ranges(starts, lengths):
    """Concatenation of arange(s, s + l) for each start s and length l."""
    lengths = np.asarray(lengths, dtype=np.int64)
    total = int(lengths.sum())
    if total == 0:
        return np.zeros(0, dtype=np.int64)
    offsets = np.repeat(np.asarray(starts, dtype=np.int64) - np.cumsum(lengths) + lengths, lengths)
    return offsets + np.arange(total)
