"""Tiny meshes built in code for the tests (numpy for structured ones, gmsh for unstructured)."""
import numpy as np

from taoreg.mesh.tetmesh import make_mesh

# Six tetrahedra filling the unit cube, sharing the main diagonal 0-6 (Kuhn triangulation).
_CUBE = np.array([[0, 1, 2, 6], [0, 2, 3, 6], [0, 3, 7, 6], [0, 7, 4, 6], [0, 4, 5, 6], [0, 5, 1, 6]])
_CORNERS = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]])


def box_mesh(n=(4, 4, 4), size=(1.0, 1.0, 1.0), origin=(0.0, 0.0, 0.0), regions=None):
    """Structured tetrahedral mesh of a box; regions(centroids) -> region ids (default all 1)."""
    n = np.asarray(n)
    axes = [np.linspace(o, o + s, k + 1) for o, s, k in zip(origin, size, n)]
    X, Y, Z = np.meshgrid(*axes, indexing="ij")
    points = np.column_stack([X.ravel(), Y.ravel(), Z.ravel()])
    ii, jj, kk = np.meshgrid(*[np.arange(k) for k in n], indexing="ij")
    base = np.column_stack([ii.ravel(), jj.ravel(), kk.ravel()])
    corner = base[:, None, :] + _CORNERS[None]  # (cells, 8, 3)
    ids = (corner[..., 0] * (n[1] + 1) + corner[..., 1]) * (n[2] + 1) + corner[..., 2]
    tets = ids[:, _CUBE].reshape(-1, 4)
    cent = points[tets].mean(axis=1)
    reg = np.ones(len(tets), dtype=np.int32) if regions is None else np.asarray(regions(cent), dtype=np.int32)
    return make_mesh(points, tets, reg, source="box")


def on_rank0(comm, fn, *args, **kwargs):
    """Build a mesh on rank 0 only (as taoreg reads one), None on the other ranks."""
    return fn(*args, **kwargs) if comm.rank == 0 else None


def model(comm, mesh, fixed=None, poisson=0.3, partition="petsc"):
    """A ForwardModel; fixed(mesh) -> bool per node, evaluated on rank 0 (default: nothing fixed)."""
    from taoreg.fem.forward import ForwardModel

    f = None
    if comm.rank == 0:
        f = np.zeros(len(mesh.points), dtype=bool) if fixed is None else fixed(mesh)
    return ForwardModel(comm, mesh, f, {None: poisson}, partition)


def ball_surface(center, radius, voxel=0.5):
    """A closed triangle surface of a ball (marching cubes of its distance function)."""
    from skimage import measure

    from taoreg.inverse.surfaces import make_surface

    g = np.arange(-radius - 2 * voxel, radius + 2.5 * voxel, voxel)
    X, Y, Z = np.meshgrid(g, g, g, indexing="ij")
    v, f, _, _ = measure.marching_cubes(np.sqrt(X**2 + Y**2 + Z**2), radius, spacing=(voxel,) * 3)
    return make_surface(v + g[0] + np.asarray(center), f, source="ball")


def cube_with_organ(n=6, size=12.0):
    """A cube of tissue (label 1) with a cubic organ (label 2) in its middle third."""
    lo, hi = size / 3, 2 * size / 3
    return box_mesh((n, n, n), (size,) * 3,
                    regions=lambda c: np.where(np.all((c > lo) & (c < hi), axis=1), 2, 1))


def cube_with_two_organs(n=8, size=12.0):
    """A cube of tissue (label 1) with two touching box organs (labels 2 and 3) side by side
    along x in its middle: two moduli to estimate."""
    lo, mid, hi = size / 4, size / 2, 3 * size / 4

    def regions(c):
        band = np.all((c[:, 1:] > size / 3) & (c[:, 1:] < 2 * size / 3), axis=1)
        return np.where(band & (c[:, 0] > lo) & (c[:, 0] < mid), 2,
                        np.where(band & (c[:, 0] > mid) & (c[:, 0] < hi), 3, 1))

    return box_mesh((n, n, n), (size,) * 3, regions=regions)
