"""Distribution of a mesh read on rank 0: partition, renumber, and send each rank its share.

After distribution the nodes are numbered so that rank p owns the contiguous block
[starts[p], starts[p+1]); every rank holds the elements it computes and assembles (each
element once over all ranks), the coordinates of their nodes and of its own nodes, and
the block-sparsity pattern of its rows of the stiffness matrix.
"""
from dataclasses import dataclass

import numpy as np

from . import partition


@dataclass
class LocalMesh:
    """One rank's part of a distributed mesh: the nodes it owns (a contiguous block of the
    new numbering) and their ghosts, its elements, and its rows' block-sparsity pattern."""

    comm: object  # mpi4py communicator
    n_nodes: int  # global number of nodes
    starts: np.ndarray  # (size + 1,) ownership ranges of nodes
    l2g: np.ndarray  # global numbers of the local nodes: owned ones first, then ghosts (sorted)
    coords: np.ndarray  # (len(l2g), 3) mm
    tets: np.ndarray  # (m, 4) local node indices of this rank's elements
    regions: np.ndarray  # (m,) region id of each local element
    elem_ids: np.ndarray  # (m,) index of each local element in the mesh as read
    labels: np.ndarray  # sorted region ids of the whole mesh
    pattern_indptr: np.ndarray  # block CSR of the owned rows ...
    pattern_indices: np.ndarray  # ... with global node numbers as columns
    new2old: np.ndarray = None  # rank 0 only: node of the mesh as read for each new number
    n_elements: int = 0  # global number of elements

    @property
    def lo(self):
        return int(self.starts[self.comm.rank])

    @property
    def hi(self):
        return int(self.starts[self.comm.rank + 1])

    @property
    def n_owned(self):
        return self.hi - self.lo

    @property
    def owned_coords(self):
        return self.coords[: self.n_owned]

    def owner_of(self, nodes):
        """Rank owning each global node number."""
        return np.searchsorted(self.starts, nodes, side="right") - 1

    def to_new(self, values):
        """Rank 0: reorder an array over the nodes of the mesh as read into the new numbering."""
        return np.asarray(values)[self.new2old]

    def new_of_old(self):
        """Rank 0: the new number of each node of the mesh as read (the inverse of new2old)."""
        inv = np.empty(len(self.new2old), dtype=np.int64)
        inv[self.new2old] = np.arange(len(self.new2old))
        return inv

    def to_old(self, values):
        """Rank 0: reorder an array over nodes in the new numbering into the order of the mesh read."""
        out = np.empty_like(values)
        out[self.new2old] = values
        return out


def distribute(comm, mesh, method="petsc"):
    """Collective. `mesh` is the TetMesh on rank 0 (None elsewhere)."""
    size = comm.size
    graph = None
    if comm.rank == 0:
        graph = partition.node_graph(mesh.tets, len(mesh.points))
    if size == 1:
        part = np.zeros(len(mesh.points), dtype=np.int32)
    elif method == "rcb":
        part = partition.rcb(mesh.points, size) if comm.rank == 0 else None
    else:
        part = partition.petsc_partition(graph, size, comm)

    payloads = None
    if comm.rank == 0:
        payloads, new2old = _split(mesh, graph, part, size)
    mine = comm.scatter(payloads, root=0)
    lm = LocalMesh(comm=comm, **mine)
    if comm.rank == 0:
        lm.new2old = new2old
    return lm


def _split(mesh, graph, part, size):
    n = len(mesh.points)
    new2old, starts = partition.renumbering(part, graph, size)
    old2new = np.empty(n, dtype=np.int64)
    old2new[new2old] = np.arange(n)
    tets = old2new[mesh.tets]
    node_part = np.searchsorted(starts, np.arange(n), side="right") - 1
    elem_rank = partition.element_owner(node_part[tets])
    g = graph[new2old][:, new2old].tocsr()
    g.sort_indices()
    labels = np.unique(mesh.regions)
    payloads = []
    for p in range(size):
        lo, hi = int(starts[p]), int(starts[p + 1])
        elems = np.flatnonzero(elem_rank == p)
        t = tets[elems]
        ghosts = np.setdiff1d(np.unique(t), np.arange(lo, hi), assume_unique=True)
        l2g = np.concatenate([np.arange(lo, hi), ghosts])
        # global -> local: owned nodes map by offset, ghosts by their rank in the sorted ghost list
        local = np.where((t >= lo) & (t < hi), t - lo, hi - lo + np.searchsorted(ghosts, t))
        rows = g[lo:hi]
        payloads.append(dict(
            n_nodes=n, starts=starts, l2g=l2g, coords=mesh.points[new2old[l2g]],
            tets=local.astype(np.int64), regions=mesh.regions[elems], elem_ids=elems,
            labels=labels, pattern_indptr=rows.indptr.astype(np.int64),
            pattern_indices=rows.indices.astype(np.int64), n_elements=len(mesh.tets)))
    return payloads, new2old
