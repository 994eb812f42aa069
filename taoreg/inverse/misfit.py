"""The data misfit: squared distances of the deformed moving organ surfaces to the reference ones.

Phi(u) = 1/2 sum_k sum_{v in S_m^k} w_v phi_k(v + u_v)^2   (seed Eq. 5, organ by organ)

Each rank evaluates the surface nodes it owns; the sums are reduced over ranks.  DataMisfit
adds further terms (an image term, landmark pairs) to it.
"""
from dataclasses import dataclass

import numpy as np


@dataclass
class OrganSurface:
    """One organ's surface nodes owned by this rank, with their weights and the distance map
    of the organ's reference surface."""

    label: int
    local: np.ndarray  # owned-node indices (node - lo) of this rank's surface nodes
    X: np.ndarray  # (k, 3) their coordinates
    w: np.ndarray  # (k,) weights
    dmap: object  # DistanceMap of the reference surface


class SurfaceMisfit:
    """Phi(u) of the organ surfaces and its derivative in u, evaluated by each rank on its own
    surface nodes; `last` keeps each organ's sums of the last evaluation (for the RMS), `value`
    its Phi (mm^2)."""

    name = "surface"

    def __init__(self, lm, organs, maps):
        """organs: {label: (global node numbers in the distributed numbering, weights)} (all ranks);
        maps: {label: DistanceMap}."""
        self.comm = lm.comm
        self.labels = sorted(organs)
        self.organs = []
        for label in self.labels:
            nodes, w = organs[label]
            own = (nodes >= lm.lo) & (nodes < lm.hi)
            local = nodes[own] - lm.lo
            self.organs.append(OrganSurface(label, local, lm.owned_coords[local], w[own], maps[label]))
        self.last = None  # per-organ (sum w phi^2, sum w) of the last evaluation
        self.value = None  # Phi of the last evaluation (mm^2)

    def __call__(self, u, grad=None):
        """Phi at displacement Vec u; with grad (a Vec), also dPhi/du written into it."""
        ua = u.getArray(readonly=True).reshape(-1, 3)
        if grad is not None:
            grad.set(0.0)
            ga = grad.getArray().reshape(-1, 3)
        sums = np.zeros((len(self.organs), 2))
        for k, o in enumerate(self.organs):
            if len(o.local) == 0:
                continue
            y = o.X + ua[o.local]
            if grad is None:
                phi = o.dmap(y, gradient=False)
            else:
                phi, dphi = o.dmap(y)
                ga[o.local] += (o.w * phi)[:, None] * dphi
            sums[k] = np.sum(o.w * phi * phi), np.sum(o.w)
        sums = self.comm.allreduce(sums)
        self.last = sums
        self.value = 0.5 * float(sums[:, 0].sum())
        return self.value

    def gauss_newton(self, u, directions):
        """G[a, b] = sum_v w_v (grad phi . a_v)(grad phi . b_v) for the displacement Vecs
        `directions` at u: the Gauss-Newton part of Phi's second derivative, the part that
        does not need phi's curvature (collective; the same matrix on every rank)."""
        ua = u.getArray(readonly=True).reshape(-1, 3)
        dirs = [d.getArray(readonly=True).reshape(-1, 3) for d in directions]
        G = np.zeros((len(dirs), len(dirs)))
        for o in self.organs:
            if len(o.local) == 0:
                continue
            _, dphi = o.dmap(o.X + ua[o.local])
            P = np.stack([np.einsum("vi,vi->v", dphi, d[o.local]) for d in dirs], axis=1)
            G += P.T @ (o.w[:, None] * P)
        return self.comm.allreduce(G)

    def patch_scores(self, u, directions, patch_mm):
        """The residuals' scores per surface patch, S[p, a] = sum_{v in p} w_v phi_v (grad phi .
        a_v), for the displacement Vecs `directions` at u: the terms of the misfit's gradient
        that come from each patch.  Patches are the cells of a grid of spacing patch_mm laid
        over each organ's surface nodes.  (collective; the same rows on every rank.)"""
        ua = u.getArray(readonly=True).reshape(-1, 3)
        dirs = [d.getArray(readonly=True).reshape(-1, 3) for d in directions]
        keys, rows = [], []
        for k, o in enumerate(self.organs):
            if len(o.local) == 0:
                continue
            phi, dphi = o.dmap(o.X + ua[o.local])
            P = np.stack([np.einsum("vi,vi->v", dphi, d[o.local]) for d in dirs], axis=1)
            cell = np.floor(o.X / patch_mm).astype(np.int64)
            keys.append(np.column_stack([np.full(len(cell), k), cell]))
            rows.append((o.w * phi)[:, None] * P)
        parts = self.comm.allgather((np.concatenate(keys) if keys else np.zeros((0, 4), np.int64),
                                     np.concatenate(rows) if rows else np.zeros((0, len(dirs)))))
        key = np.concatenate([a for a, _ in parts])
        val = np.concatenate([b for _, b in parts])
        _, patch = np.unique(key, axis=0, return_inverse=True)
        S = np.zeros((patch.max() + 1 if len(patch) else 0, len(dirs)))
        np.add.at(S, patch.ravel(), val)
        return S

    def rms(self, sums=None):
        """RMS surface distance (mm) per organ label, from the last evaluation."""
        s = self.last if sums is None else sums
        return {o.label: float(np.sqrt(s[k, 0] / s[k, 1])) if s[k, 1] > 0 else 0.0
                for k, o in enumerate(self.organs)}

    def total_rms(self, sums=None):
        s = self.last if sums is None else sums
        return float(np.sqrt(s[:, 0].sum() / max(s[:, 1].sum(), 1e-300)))


class DataMisfit:
    """The surface misfit plus further data terms (taoreg.inverse.image, taoreg.inverse.pairs):

        Phi_data(u) = Phi_S(u) + sum_t Phi_t(u)

    Each term t (a DataTerm, taoreg.inverse.interfaces) is called as t(u, grad) and adds its
    derivative into grad after the surface term has written its own, so that one adjoint
    solve serves them all.  The RMS distances, the patch scores (the contours' errors, for
    the uncertainty of E) and `last` are the surface term's (a SurfaceTerm); `values` holds
    each term's Phi of the last evaluation (mm^2), the surface term's first."""

    def __init__(self, surface, terms=()):
        self.surface = surface
        self.terms = list(terms)

    @property
    def last(self):
        return self.surface.last

    @property
    def values(self):
        return {t.name: t.value for t in [self.surface] + self.terms}

    def __call__(self, u, grad=None):
        phi = self.surface(u, grad=grad)
        for t in self.terms:
            phi += t(u, grad=grad)
        return phi

    def gauss_newton(self, u, directions):
        G = self.surface.gauss_newton(u, directions)
        for t in self.terms:
            G = G + t.gauss_newton(u, directions)
        return G

    def patch_scores(self, u, directions, patch_mm):
        return self.surface.patch_scores(u, directions, patch_mm)

    def rms(self, sums=None):
        return self.surface.rms(sums)

    def total_rms(self, sums=None):
        return self.surface.total_rms(sums)
