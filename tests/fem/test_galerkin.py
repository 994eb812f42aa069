"""The Galerkin model on the span of the full model's solutions (taoreg.fem.galerkin): exact
in its span, the K-orthogonal projection elsewhere, its residual check, on 1 and 2 ranks."""
import numpy as np
import pytest

from taoreg.fem.galerkin import CHECK_RTOL, GalerkinBasis
from tests.helpers.meshes import cube_with_organ, model, on_rank0

pytestmark = pytest.mark.mpi


def bottom_fixed(mesh):
    return mesh.points[:, 2] < 1e-9


def loads(fw, seed):
    """A reproducible random force on every node (any number of ranks), zero at fixed dofs."""
    rng = np.random.default_rng(seed)
    f = fw.vec()
    lo, hi = f.getOwnershipRange()
    f.getArray()[:] = rng.normal(size=f.getSize())[lo:hi]
    fw.zero_fixed(f)
    return f


def rel(a, b):
    d = a.copy()
    d.axpy(-1.0, b)
    return d.norm() / b.norm()


@pytest.fixture
def fw(comm):
    m = model(comm, on_rank0(comm, cube_with_organ), fixed=bottom_fixed, poisson=0.45)
    m.set_moduli(np.array([10.0, 30.0]))
    m.reduce()
    yield m
    m.destroy()


def galerkin_solve(fw, f, checked=False):
    u = fw.vec()
    fw.galerkin.active, fw.galerkin.checked = True, checked
    try:
        fw.solve(f, u)
    finally:
        fw.galerkin.active = fw.galerkin.checked = False
    return u


def test_a_full_solution_joins_the_basis_and_is_reproduced(fw):
    f1, f2 = loads(fw, 1), loads(fw, 2)
    u1, u2 = fw.vec(), fw.vec()
    fw.solve(f1, u1)
    fw.solve(f2, u2)
    assert fw.galerkin.size == 2 and not fw.reduced_last
    f = f1.copy()
    f.axpby(-0.7, 2.0, f2)  # f = 2 f1 - 0.7 f2: its solution is in the span
    u = u1.copy()
    u.axpby(-0.7, 2.0, u2)
    solves = fw.solver.solves
    ug = galerkin_solve(fw, f)
    assert fw.solver.solves == solves and fw.reduced_last and fw.galerkin.solves == 1
    assert rel(ug, u) < 1e-10
    f3 = loads(fw, 3)  # not in the span: only the projection
    u3 = fw.vec()
    g3 = galerkin_solve(fw, f3)
    fw.solve(f3, u3)
    assert rel(g3, u3) > 1e-2


def test_the_projections_are_those_of_K_at_any_E(fw, comm):
    for seed in (1, 2, 3):
        fw.solve(loads(fw, seed), fw.vec())
    g = fw.galerkin
    E = np.array([7.0, 55.0])
    fw.set_moduli(E)
    V = g.V
    KV = np.empty_like(V)
    v, out = fw.vec(), fw.vec()
    for j in range(g.size):
        v.getArray()[:] = V[:, j]
        fw.K.mult(v, out)
        KV[:, j] = out.getArray()
    A = comm.allreduce(V.T @ KV)
    assert np.abs(A - np.tensordot(E, g.P, axes=1)).max() < 1e-10 * np.abs(A).max()
    assert np.abs(comm.allreduce(V.T @ V) - np.eye(g.size)).max() < 1e-12  # orthonormal


def test_elsewhere_it_is_the_K_orthogonal_projection(fw, comm):
    for seed in (1, 2, 3):
        fw.solve(loads(fw, seed), fw.vec())
    fw.set_moduli(np.array([10.0, 90.0]))  # another E: no solution of it is in the span
    f = loads(fw, 1)
    ug = galerkin_solve(fw, f)
    r = fw.vec()
    fw.K.mult(ug, r)
    r.axpy(-1.0, f)
    fw.zero_fixed(r)
    assert r.norm() > 1e-3 * f.norm()  # not the solution ...
    ortho = comm.allreduce(fw.galerkin.V.T @ r.getArray())
    assert np.abs(ortho).max() < 1e-10 * f.norm()  # ... but its residual is orthogonal to V


def test_the_checked_solve_takes_the_galerkin_one_only_where_its_residual_passes(fw):
    f = loads(fw, 1)
    u = fw.vec()
    fw.solve(f, u)
    solves = fw.solver.solves
    galerkin_solve(fw, f, checked=True)
    assert fw.reduced_last and fw.solver.solves == solves  # in the span: no solve of K
    fw.set_moduli(np.array([10.0, 90.0]))
    size = fw.galerkin.size
    ug = galerkin_solve(fw, f, checked=True)
    assert not fw.reduced_last and fw.solver.solves == solves + 1 and fw.galerkin.size == size + 1
    r = fw.vec()
    fw.K.mult(ug, r)
    r.axpy(-1.0, f)
    fw.zero_fixed(r)
    assert r.norm() < CHECK_RTOL["forward"] * f.norm()  # the full solve's
    assert fw.galerkin.passes(fw.K, f, ug, "forward")


def test_a_dependent_vector_is_dropped_and_the_basis_has_a_bound(fw):
    f = loads(fw, 1)
    u = fw.vec()
    fw.solve(f, u)
    g = fw.galerkin
    assert g.size == 1
    w = u.copy()
    w.scale(-3.0)
    assert not g.add(w) and g.size == 1
    small = GalerkinBasis(fw.stiffness, fw.comm, max_vectors=2)
    for seed in (1, 2, 3):
        small.add(loads(fw, seed))
    assert small.size == 2 and small.full
    small.destroy()
