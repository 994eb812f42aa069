"""Splitting the nodes of a mesh over ranks, and the renumbering that makes each rank's nodes contiguous.

Runs on rank 0 on the whole mesh (the graph partitioner is called collectively).
"""
import numpy as np
import scipy.sparse as sp
from petsc4py import PETSc
from scipy.sparse.csgraph import reverse_cuthill_mckee


def node_graph(tets, n_nodes):
    """Symmetric node adjacency (CSR, with the diagonal): the block pattern of the stiffness matrix."""
    a, b = np.meshgrid(np.arange(4), np.arange(4), indexing="ij")
    rows = tets[:, a.ravel()].ravel()
    cols = tets[:, b.ravel()].ravel()
    g = sp.csr_matrix((np.ones(len(rows), dtype=np.int8), (rows, cols)), shape=(n_nodes, n_nodes))
    g.sum_duplicates()
    g.sort_indices()
    return g


def rcb(points, nparts):
    """Recursive coordinate bisection: split along the longest extent, sizes in proportion to parts."""
    part = np.zeros(len(points), dtype=np.int32)

    def split(idx, first, count):
        if count == 1:
            part[idx] = first
            return
        x = points[idx]
        axis = int(np.argmax(x.max(axis=0) - x.min(axis=0)))
        left = count // 2
        k = (len(idx) * left) // count
        order = np.argsort(x[:, axis], kind="stable")
        split(idx[order[:k]], first, left)
        split(idx[order[k:]], first + left, count - left)

    split(np.arange(len(points)), 0, nparts)
    return part


def petsc_partition(graph, nparts, comm):
    """PETSc MatPartitioning (PTScotch or ParMETIS, -part_mat_partitioning_type) of the node graph.

    Collective; the graph lives on rank 0 (the other ranks pass None).  Returns the part of
    every node on rank 0, None elsewhere.
    """
    n = graph.shape[0] if comm.rank == 0 else 0
    n = comm.bcast(n, root=0)
    adj = PETSc.Mat().create(comm=PETSc.COMM_WORLD)
    nloc = n if comm.rank == 0 else 0
    adj.setSizes(((nloc, n), (nloc, n)))
    adj.setType(PETSc.Mat.Type.AIJ)
    if comm.rank == 0:
        g = graph.tocsr().astype(np.float64)
        g.setdiag(0)  # a partitioner wants the graph without self-loops
        g.eliminate_zeros()
        indptr, indices = g.indptr.astype(PETSc.IntType), g.indices.astype(PETSc.IntType)
    else:
        indptr, indices = np.zeros(1, dtype=PETSc.IntType), np.zeros(0, dtype=PETSc.IntType)
    adj.setPreallocationCSR((indptr, indices))
    adj.setValuesCSR(indptr, indices, np.ones(len(indices)))
    adj.assemble()
    mp = PETSc.MatPartitioning().create(comm=PETSc.COMM_WORLD)
    mp.setOptionsPrefix("part_")
    mp.setAdjacency(adj)
    mp.setType("ptscotch" if PETSc.Sys.hasExternalPackage("ptscotch") else "parmetis")
    mp.setFromOptions()
    iset = PETSc.IS().create(comm=PETSc.COMM_WORLD)
    mp.apply(iset)
    part = iset.getIndices().astype(np.int32)
    iset.destroy()
    mp.destroy()
    adj.destroy()
    return part if comm.rank == 0 else None


def renumbering(part, graph, nparts):
    """New node order: parts in rank order, each part in reverse Cuthill-McKee order (locality).

    Returns new2old (n,) and the start of each part's block of new numbers (nparts + 1,).
    """
    new2old = []
    for p in range(nparts):
        nodes = np.flatnonzero(part == p)
        if len(nodes) > 1:
            sub = graph[nodes][:, nodes]
            nodes = nodes[reverse_cuthill_mckee(sub.tocsr(), symmetric_mode=True)]
        new2old.append(nodes)
    starts = np.concatenate([[0], np.cumsum([len(x) for x in new2old])])
    return np.concatenate(new2old).astype(np.int64), starts.astype(np.int64)


def element_owner(node_part_of_tets):
    """Each element goes to the rank that owns most of its nodes (ties: the first of them)."""
    p = node_part_of_tets
    counts = (p[:, :, None] == p[:, None, :]).sum(axis=2)
    return p[np.arange(len(p)), np.argmax(counts, axis=1)]
