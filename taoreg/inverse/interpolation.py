"""The P1 interpolation of a displacement at fixed material points, as a distributed PETSc Mat.

    (P u)_{3i+c} = sum_a lambda_ia u_{3 n_ia + c},   i a point, a the 4 nodes n_ia of its
    tetrahedron in the undeformed mesh, lambda_ia its barycentric coordinates there.

The points do not move with u (they are material points), so P is built once; u(x_i) is
one MatMult and the derivative of a data term sum_i r_i . u(x_i) is P^T r (MatMultTranspose,
which adds the contributions of every rank's points to the nodes they touch, ghosts
included).  Each rank holds the rows of its own points; collective.
"""
import numpy as np
from petsc4py import PETSc

__all__ = ["PointInterpolation", "split_points"]


class PointInterpolation:
    """u at this rank's points (interpolate) and P^T r added into a gradient (add_transpose)."""

    def __init__(self, comm, lm, nodes, bary):
        """lm: the LocalMesh (its owned nodes are this rank's columns, 3 per node); nodes (k,
        4): global node numbers (distributed numbering) of each point's tetrahedron; bary (k,
        4) its barycentric coordinates."""
        nodes = np.asarray(nodes, dtype=PETSc.IntType).reshape(-1, 4)
        bary = np.asarray(bary, dtype=PETSc.ScalarType).reshape(-1, 4)
        order = np.argsort(nodes, axis=1)  # the CSR rows' columns sorted, as MatSetPreallocationCSR asks
        nodes, bary = np.take_along_axis(nodes, order, 1), np.take_along_axis(bary, order, 1)
        k = len(nodes)
        self.n_points = k
        cols = 3 * nodes[:, None, :] + np.arange(3, dtype=PETSc.IntType)[None, :, None]  # (k, 3, 4)
        vals = np.ascontiguousarray(np.broadcast_to(bary[:, None, :], (k, 3, 4)))
        indptr = np.arange(0, 12 * k + 1, 4, dtype=PETSc.IntType)
        self.P = PETSc.Mat().createAIJ(((3 * k, None), (3 * lm.n_owned, None)),
                                       csr=(indptr, cols.reshape(-1), vals.reshape(-1)), comm=comm)
        self.P.assemble()
        self.values = self.P.createVecLeft()  # (3k,) work Vec: u at the points, or r

    def interpolate(self, u):
        """u(x_i) of this rank's points, (k, 3): a view of a work Vec, valid until the next call."""
        self.P.mult(u, self.values)
        return self.values.getArray(readonly=True).reshape(-1, 3)

    def add_transpose(self, r, grad):
        """grad += P^T r for r (k, 3) at this rank's points (collective)."""
        self.values.getArray()[:] = np.asarray(r, dtype=PETSc.ScalarType).reshape(-1)
        self.P.multTransposeAdd(self.values, grad, grad)

    def apply(self, directions):
        """[P d] of displacement Vecs, each (k, 3): the directions at the points."""
        out = []
        for d in directions:
            self.P.mult(d, self.values)
            out.append(self.values.getArray(readonly=True).reshape(-1, 3).copy())
        return out

    def destroy(self):
        self.P.destroy()
        self.values.destroy()


def split_points(comm, arrays):
    """Collective: rank 0's arrays over points (each of length k, None elsewhere), cut in
    contiguous, nearly equal shares, one per rank; returns this rank's share of each."""
    parts = None
    if comm.rank == 0:
        k = len(arrays[0])
        cuts = np.linspace(0, k, comm.size + 1).round().astype(int)
        parts = [[a[cuts[p]:cuts[p + 1]] for a in arrays] for p in range(comm.size)]
    return comm.scatter(parts, root=0)
