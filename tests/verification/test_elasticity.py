"""Forward solutions: patch test, thick hollow sphere, and scikit-fem as an independent check."""
import numpy as np
import pytest

from taoreg.fem import boundary
from taoreg.mesh import cad
from taoreg.mesh.tetmesh import boundary_faces, face_area_normals
from tests.helpers.meshes import model, on_rank0

pytestmark = pytest.mark.mpi

DIRECT = dict(prescribed_ksp_type="preonly", prescribed_pc_type="cholesky",
              prescribed_pc_factor_mat_solver_type="mumps")


def test_patch_test_linear_field_reproduced(comm, petsc_options):
    """A linear displacement prescribed on the boundary of an unstructured mesh is exact inside."""
    petsc_options(**DIRECT)
    mesh = on_rank0(comm, cad.box_with_inclusion, 10.0, 3.0, 1.5)
    m = model(comm, mesh, poisson=0.35)
    m.set_E([7.0, 7.0])  # one material: a linear field is then an exact solution
    A = np.array([[0.01, -0.02, 0.005], [0.03, 0.0, -0.01], [0.002, 0.015, -0.02]])
    c = np.array([0.1, -0.2, 0.3])
    exact = outer = None
    if comm.rank == 0:
        exact = mesh.points @ A.T + c
        outer = boundary.outer_boundary_nodes(mesh)
    nodes = comm.bcast(m.lm.to_new(outer) if comm.rank == 0 else None)
    d = m.scatter_nodal(exact)
    u = m.vec()
    m.solve_prescribed(nodes, d, m.vec(), u)
    U = m.gather_nodal(u)
    if comm.rank == 0:
        inner = ~outer
        assert inner.sum() > 100
        assert np.abs(U[inner] - exact[inner]).max() < 1e-10
    m.destroy()


def sphere_error(comm, h, a=1.0, b=2.0, E=5.0, nu=0.3, p=0.2):
    """L2 error of the displacement of a thick sphere under internal pressure (outer surface
    held at the exact displacement, so no rigid-body motion)."""
    def exact(x):
        r = np.linalg.norm(x, axis=-1, keepdims=True)
        ur = p * a**3 * (2 * (1 - 2 * nu) * r**3 + (1 + nu) * b**3) / (2 * E * (b**3 - a**3) * r**2)
        return ur * x / r

    mesh = on_rank0(comm, cad.hollow_sphere, a, b, h)
    m = model(comm, mesh, poisson=nu)
    m.set_E([E])
    F = outer = uex = None
    if comm.rank == 0:
        faces, _, out = boundary_faces(mesh.tets, mesh.regions)
        faces = faces[out < 0]
        r = np.linalg.norm(mesh.points[faces].mean(axis=1), axis=1)
        cavity = faces[r < 0.5 * (a + b)]
        an = face_area_normals(mesh.points, cavity)  # out of the solid, into the cavity
        F = np.zeros_like(mesh.points)
        for k in range(3):
            np.add.at(F, cavity[:, k], -p * an / 3.0)  # the cavity pressure pushes the wall outwards
        outer = np.zeros(len(mesh.points), dtype=bool)
        outer[faces[r >= 0.5 * (a + b)].ravel()] = True
        uex = exact(mesh.points)
    nodes = comm.bcast(m.lm.to_new(outer) if comm.rank == 0 else None)
    u = m.vec()
    m.solve_prescribed(nodes, m.scatter_nodal(uex), m.scatter_nodal(F), u)
    U = m.gather_nodal(u)
    err = None
    if comm.rank == 0:
        # 4-point Gauss rule on each tetrahedron
        al, be = 0.5854101966249685, 0.1381966011250105
        bary = np.full((4, 4), be) + np.eye(4) * (al - be)
        X = mesh.points[mesh.tets]
        vol = np.abs(np.einsum("ij,ij->i", X[:, 1] - X[:, 0],
                               np.cross(X[:, 2] - X[:, 0], X[:, 3] - X[:, 0]))) / 6
        e2 = 0.0
        for q in bary:
            xq = np.einsum("a,eai->ei", q, X)
            uq = np.einsum("a,eai->ei", q, U[mesh.tets])
            e2 += np.sum(vol * 0.25 * np.sum((uq - exact(xq)) ** 2, axis=1))
        # effective element size: the mesher does not halve its sizes exactly near curved faces
        err = (np.sqrt(e2), (vol.sum() / len(vol)) ** (1 / 3))
    m.destroy()
    return comm.bcast(err)


def test_hollow_sphere_converges_at_second_order(comm, petsc_options):
    petsc_options(**DIRECT)
    errs, hs = np.array([sphere_error(comm, h) for h in (0.6, 0.3, 0.15)]).T
    rates = np.log(errs[:-1] / errs[1:]) / np.log(hs[:-1] / hs[1:])
    assert errs[-1] < 2e-3, errs
    assert np.all((rates > 1.8) & (rates < 2.3)), rates


def skfem_solution(mesh, E_reg, nu, fixed, F):
    import skfem
    from skfem.helpers import ddot, sym_grad, trace

    sm = skfem.MeshTet(mesh.points.T.copy(), mesh.tets.T.copy())
    basis = skfem.Basis(sm, skfem.ElementVector(skfem.ElementTetP1()))
    b0 = basis.with_element(skfem.ElementTetP0())
    E = E_reg[np.searchsorted(np.unique(mesh.regions), mesh.regions)]
    lam = E * nu / ((1 + nu) * (1 - 2 * nu))
    mu = E / (2 * (1 + nu))

    @skfem.BilinearForm
    def a(u, v, w):
        eu, ev = sym_grad(u), sym_grad(v)
        return 2 * w.mu * ddot(eu, ev) + w.lam * trace(eu) * trace(ev)

    K = a.assemble(basis, lam=b0.interpolate(lam), mu=b0.interpolate(mu))
    dofs = basis.nodal_dofs  # (3, n): dof of component i of node k
    f = np.zeros(basis.N)
    f[dofs.T.ravel()] = F.ravel()
    D = dofs[:, fixed].ravel()
    x = skfem.solve(*skfem.condense(K, f, D=D))
    return x[dofs.T].reshape(-1, 3)


def test_agrees_with_scikit_fem(comm, petsc_options):
    """Same mesh, materials and loads, solved independently by scikit-fem."""
    petsc_options(elast_ksp_type="preonly", elast_pc_type="cholesky",
                  elast_pc_factor_mat_solver_type="mumps")
    mesh = on_rank0(comm, cad.box_with_inclusion, 10.0, 3.0, 1.2)
    nu = 0.42
    E = np.array([4.0, 20.0])
    m = model(comm, mesh, fixed=lambda mesh: mesh.points[:, 2] < 1e-9, poisson=nu)
    m.set_E(E)
    F = boundary.pressure_forces(mesh, {2: 0.5}) if comm.rank == 0 else None
    if comm.rank == 0:
        top = mesh.points[:, 2] > 10 - 1e-9
        F[top, 0] += 0.05  # a shear load as well
    u = m.vec()
    m.solve(m.scatter_nodal(F), u)
    U = m.gather_nodal(u)
    if comm.rank == 0:
        ref = skfem_solution(mesh, E, nu, mesh.points[:, 2] < 1e-9, F)
        assert np.abs(U).max() > 0.01
        assert np.linalg.norm(U - ref) < 1e-8 * np.linalg.norm(ref)
    m.destroy()
