"""The assembled stiffness matrix K(E) = sum_r E_r K_r (serial and on 2 ranks)."""
import numpy as np
import pytest
from petsc4py import PETSc

from taoreg.fem import stiffness
from taoreg.mesh import cad
from tests.helpers.meshes import box_mesh, model, on_rank0

pytestmark = pytest.mark.mpi


@pytest.fixture(scope="module")
def inclusion_mesh():
    comm = PETSc.COMM_WORLD.tompi4py()
    return on_rank0(comm, cad.box_with_inclusion, 10.0, 3.0, 1.5)


def rel_norm(A, B):
    D = A.copy()
    D.axpy(-1.0, B)
    return D.norm(PETSc.NormType.FROBENIUS) / B.norm(PETSc.NormType.FROBENIUS)


@pytest.mark.parametrize("partition", ["petsc", "rcb"])
def test_K_symmetric_with_rigid_body_null_space(comm, inclusion_mesh, partition):
    m = model(comm, inclusion_mesh, partition=partition)
    m.set_E([3.0, 12.0])
    K = m.K
    assert K.getBlockSize() == 3
    assert K.isSymmetric(1e-12 * K.norm(PETSc.NormType.INFINITY))
    scale = K.norm(PETSc.NormType.INFINITY)
    y = m.vec()
    for v in m.solver.nullspace.getVecs():
        K.mult(v, y)
        assert y.norm(PETSc.NormType.INFINITY) < 1e-12 * scale * v.norm(PETSc.NormType.INFINITY)
    m.destroy()


def test_K_linear_in_E_and_dK_dE_matches_finite_difference(comm, inclusion_mesh):
    m = model(comm, inclusion_mesh, fixed=lambda mesh: mesh.points[:, 2] < 1e-9)
    E = np.array([3.0, 12.0])
    m.set_E(E)
    K1 = m.K.copy()
    m.set_E(2 * E)
    K2 = m.K.copy()
    K1.scale(2.0)
    assert rel_norm(K2, K1) < 1e-14

    rng = np.random.default_rng(comm.rank)
    u, lam = m.vec(), m.vec()
    u.setArray(rng.normal(size=u.getLocalSize()))
    lam.setArray(rng.normal(size=lam.getLocalSize()))
    m.zero_fixed(u)
    m.zero_fixed(lam)
    m.set_E(E)
    exact = m.stiffness.region_products(lam, u)
    y = m.vec()
    for r in range(2):
        h = 1e-3 * E[r]
        Ep = E.copy()
        Ep[r] += h
        m.set_E(Ep)
        m.K.mult(u, y)
        plus = lam.dot(y)
        m.set_E(E)
        m.K.mult(u, y)
        fd = (plus - lam.dot(y)) / h
        assert abs(fd - exact[r]) < 1e-8 * abs(exact[r])
        # K_r u as a vector agrees with the scalar products
        m.stiffness.region_apply(r, u, y)
        assert np.isclose(lam.dot(y), exact[r], rtol=1e-12)
    m.destroy()


def test_region_matrices_are_the_stored_blocks_and_sum_to_K(comm, inclusion_mesh):
    """The products with dK/dE_r run on BSR views of the stored values (no copy), which
    summed with the moduli give K(E) u."""
    m = model(comm, inclusion_mesh, fixed=lambda mesh: mesh.points[:, 2] < 1e-9)
    E = np.array([3.0, 12.0])
    m.set_E(E)
    st = m.stiffness
    u = m.vec()
    u.setArray(np.random.default_rng(comm.rank).normal(size=u.getLocalSize()))
    Ku, y = m.vec(), m.vec()
    m.K.mult(u, Ku)
    total = np.zeros(u.getLocalSize())
    for r in range(2):
        st.region_apply(r, u, y)
        total += E[r] * y.getArray()
        assert np.shares_memory(st._region_matrix(r).data, st.region_vals[r])
    assert np.abs(total - Ku.getArray()).max() <= 1e-12 * Ku.norm(PETSc.NormType.INFINITY)
    m.destroy()


def test_every_element_assembled_once_and_nodes_contiguous(comm):
    mesh = on_rank0(comm, box_mesh, (5, 4, 3), (5.0, 4.0, 3.0))
    m = model(comm, mesh)
    lm = m.lm
    assert comm.allreduce(len(lm.tets)) == 5 * 4 * 3 * 6
    ids = np.concatenate(comm.allgather(lm.elem_ids))
    assert np.array_equal(np.sort(ids), np.arange(5 * 4 * 3 * 6))
    assert lm.starts[0] == 0 and lm.starts[-1] == lm.n_nodes and np.all(np.diff(lm.starts) > 0)
    lo, hi = m.K.getOwnershipRange()
    assert (lo, hi) == (3 * lm.lo, 3 * lm.hi)
    m.destroy()


def test_unchanged_E_keeps_the_matrix_state(comm, inclusion_mesh):
    m = model(comm, inclusion_mesh, fixed=lambda mesh: mesh.points[:, 2] < 1e-9)
    assert m.set_E([1.0, 2.0])
    state = m.K.stateGet()
    assert not m.set_E([1.0, 2.0])  # no rewrite: the preconditioner stays valid
    assert m.K.stateGet() == state
    assert m.set_E([1.0, 3.0])
    assert m.K.stateGet() != state
    m.destroy()


@pytest.mark.parametrize("batch", [None, 7])
def test_updates_for_changed_regions_match_a_fresh_assembly(comm, inclusion_mesh, monkeypatch, batch):
    # a new E adds (E_new - E_old) K_r for the changed regions only: after many updates,
    # some changing one region, some both, K equals a matrix assembled at once (with the
    # updates in batches of 7 blocks, the tiny mesh's regions take many batches too)
    fixed = lambda mesh: mesh.points[:, 2] < 1e-9  # noqa: E731
    if batch:
        monkeypatch.setattr(stiffness, "UPDATE_BATCH", batch)
    m = model(comm, inclusion_mesh, fixed=fixed)
    rng = np.random.default_rng(0)  # the same sequence on every rank
    E = np.array([3.0, 12.0])
    m.set_E(E)
    for k in range(60):
        E = E.copy()
        E[k % 2 if k % 3 else slice(None)] *= rng.uniform(0.5, 2.0)
        assert m.set_E(E)
    monkeypatch.undo()
    fresh = model(comm, inclusion_mesh, fixed=fixed)  # its node numbering may differ on 2 ranks
    fresh.set_E(E)
    x = rng.normal(size=(len(inclusion_mesh.points), 3)) if comm.rank == 0 else None
    out = []
    for mm in (m, fresh):  # what PETSc multiplies with is what was written, compared in file order
        y = mm.vec()
        mm.K.mult(mm.scatter_nodal(x), y)
        out.append(mm.gather_nodal(y))
    if comm.rank == 0:
        assert np.abs(out[0] - out[1]).max() < 1e-13 * np.abs(out[1]).max()
    m.destroy()
    fresh.destroy()


def _poisson_model(comm, mesh, nu, variable=(1, 2)):
    from taoreg.fem.forward import ForwardModel

    f = mesh.points[:, 2] < 1e-9 if comm.rank == 0 else None
    return ForwardModel(comm, mesh, f, {None: nu[0], 2: nu[1]}, variable_poisson=variable)


@pytest.mark.parametrize("batch", [None, 7])
def test_poisson_updates_match_a_fresh_assembly(comm, inclusion_mesh, monkeypatch, batch):
    # K_r(nu) = l(nu) K_lambda,r + m(nu) K_mu,r: after updates of E and nu in either region,
    # K equals a matrix assembled at once with the last nu
    if batch:
        monkeypatch.setattr(stiffness, "UPDATE_BATCH", batch)
    m = _poisson_model(comm, inclusion_mesh, (0.3, 0.45))
    rng = np.random.default_rng(1)
    E, nu = np.array([3.0, 12.0]), np.array([0.3, 0.45])
    m.set_moduli(E, nu)
    for k in range(12):
        E, nu = E.copy(), nu.copy()
        if k % 3:
            nu[k % 2] = rng.uniform(0.05, 0.49)
        else:
            E[k % 2] *= rng.uniform(0.5, 2.0)
        assert m.set_moduli(E, nu)
    monkeypatch.undo()
    fresh = _poisson_model(comm, inclusion_mesh, nu, variable=())
    fresh.set_E(E)
    x = rng.normal(size=(len(inclusion_mesh.points), 3)) if comm.rank == 0 else None
    out = []
    for mm in (m, fresh):
        y = mm.vec()
        mm.K.mult(mm.scatter_nodal(x), y)
        out.append(mm.gather_nodal(y))
    if comm.rank == 0:
        assert np.abs(out[0] - out[1]).max() < 1e-12 * np.abs(out[1]).max()
    np.testing.assert_allclose(m.stiffness.coefficients, fresh.stiffness.coefficients, rtol=1e-14)
    m.destroy()
    fresh.destroy()


def test_dK_dnu_matches_finite_difference(comm, inclusion_mesh):
    m = _poisson_model(comm, inclusion_mesh, (0.3, 0.45))
    E, nu = np.array([3.0, 12.0]), np.array([0.3, 0.45])
    m.set_moduli(E, nu)
    rng = np.random.default_rng(comm.rank)
    u, lam, y = m.vec(), m.vec(), m.vec()
    u.setArray(rng.normal(size=u.getLocalSize()))
    lam.setArray(rng.normal(size=lam.getLocalSize()))
    m.zero_fixed(u)
    m.zero_fixed(lam)
    exact = m.stiffness.derivative_products(lam, u, [(0, "nu"), (1, "nu")])
    for r in range(2):
        h = 1e-6
        vals = []
        for sign in (1, -1):
            nup = nu.copy()
            nup[r] += sign * h
            m.set_moduli(E, nup)
            m.K.mult(u, y)
            vals.append(lam.dot(y))
        m.set_moduli(E, nu)
        fd = (vals[0] - vals[1]) / (2 * h)
        assert abs(fd - exact[r]) < 1e-6 * abs(exact[r])
        m.stiffness.derivative_apply((r, "nu"), u, y)
        assert np.isclose(lam.dot(y), exact[r], rtol=1e-12)
    with pytest.raises(ValueError, match="cannot change"):
        _poisson_model(comm, inclusion_mesh, (0.3, 0.45), variable=(2,)).set_moduli(E, [0.2, 0.45])
    m.destroy()
