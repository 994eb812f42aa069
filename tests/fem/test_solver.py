"""The elasticity solver: the lagged factorization through an E phase, and its cost model."""
import numpy as np
import pytest
from mpi4py import MPI

from taoreg.errors import InputError
from taoreg.fem.solver import (
    FACTOR_REFERENCE_DOFS,
    cg_iterations,
    choose_direct,
    machine_memory,
    predicted_factor_bytes,
    refactor_needed,
)
from tests.helpers.meshes import cube_with_organ, model, on_rank0

pytestmark = pytest.mark.mpi


def test_cg_iterations_bound():
    assert cg_iterations(1.0, 1e-10) == 1
    # kappa 4: q = 1/3, 2 q^k <= 1e-10 needs k >= 21.6
    assert cg_iterations(4.0, 1e-10) == 22
    ks = [cg_iterations(k, 1e-10) for k in (1.01, 1.1, 2.0, 10.0, 100.0)]
    assert ks == sorted(ks) and ks[0] < ks[-1]


def test_refactor_needed():
    # no factor yet, or a K of another shape: rebuild
    assert refactor_needed(None, [1.0, 2.0], 1e-10, 15)
    assert refactor_needed([1.0, 2.0], [1.0, 2.0, 3.0], 1e-10, 15)
    # a 1% change needs 5 iterations: keep the factor
    assert not refactor_needed([1.0, 2.0], [1.0, 2.02], 1e-10, 15)
    # a 10x change needs 37: rebuild
    assert refactor_needed([1.0, 2.0], [1.0, 20.0], 1e-10, 15)
    assert not refactor_needed([1.0, 2.0], [1.0, 20.0], 1e-10, 40)
    # all E scaled alike still changes K against the fixed rows (ratio 1)
    assert refactor_needed([1.0, 2.0], [10.0, 20.0], 1e-10, 15)
    # a part of zero coefficient (lambda at nu = 0) that stays zero is no change; one that
    # becomes non-zero is a new K
    assert not refactor_needed([1.0, 0.0, 2.0], [1.0, 0.0, 2.02], 1e-10, 15)
    assert refactor_needed([1.0, 0.0, 2.0], [1.0, 0.1, 2.0], 1e-10, 15)
    assert refactor_needed([1.0, 0.1, 2.0], [1.0, 0.0, 2.0], 1e-10, 15)


def _model_and_rhs(comm):
    mesh = on_rank0(comm, cube_with_organ)
    m = model(comm, mesh, fixed=lambda ms: ms.points[:, 2] < 1e-9, poisson=0.4)
    assert m.direct  # a small mesh is factorized by default
    F = None
    if comm.rank == 0:
        F = np.zeros_like(mesh.points)
        F[mesh.points[:, 2] > 12 - 1e-9] = [0.3, -0.1, 0.2]
    return m, m.scatter_nodal(F)


def _solved(comm, E=(10.0, 30.0)):
    """The model, its right-hand side and the solution for E, with the factor of E built."""
    m, f = _model_and_rhs(comm)
    m.set_E(np.asarray(E))
    u = m.vec()
    m.solve(f, u)
    return m, f, u


def _fresh_solution(m, f, E):
    """The solution for E by a model that has never seen another E."""
    m.solver.lag(False)
    m.set_E(E)
    u = m.vec()
    m.solve(f, u)
    m.solver.lag(True)
    return u


def test_lagged_factor_gives_the_solution_within_the_bound(comm):
    m, f, u = _solved(comm)
    s = m.solver
    rebuilds = s.rebuilds
    s.lag(True, max_its=1000)  # never refactor: the factor of E0 is kept
    E1 = np.array([10.0, 36.0])
    m.set_E(E1)
    its = m.solve(f, u)
    assert s.rebuilds == rebuilds
    assert 1 < its <= cg_iterations(36.0 / 30.0, s.ksp.getTolerances()[0])
    ref = _fresh_solution(m, f, E1)
    ref.axpy(-1.0, u)
    assert ref.norm() <= 1e-8 * u.norm()


def test_lagged_factor_is_rebuilt_past_the_iteration_limit(comm):
    m, f, u = _solved(comm)
    s = m.solver
    s.lag(True, max_its=15)
    rebuilds = s.rebuilds
    m.set_E([10.0, 300.0])  # ~120 iterations with the old factor
    its = m.solve(f, u)
    assert s.rebuilds == rebuilds + 1 and its == 1
    m.set_E([10.0, 301.0])  # 0.3%: the new factor is kept
    its = m.solve(f, u)
    assert s.rebuilds == rebuilds + 1 and its > 1
    s.lag(False)
    m.set_E([10.0, 302.0])  # out of the lagged phase every new E is factorized
    assert m.solve(f, u) == 1 and s.rebuilds == rebuilds + 2


def test_a_lagged_solve_whose_warm_start_diverges_is_solved_again_from_zero(comm):
    # E up 10^4 and a right-hand side 100x smaller: the previous solution, as a start, has a
    # residual 10^6 ||b||, past PETSc's dtol (DIVERGED_DTOL after 0 iterations).
    m, f, u = _solved(comm)
    E0 = np.array([10.0, 30.0])
    s = m.solver
    s.lag(True)
    b = f.copy()
    b.scale(1e-2)
    m.set_E(E0 * 1e4)
    m.solve(b, u, what="adjoint")
    assert s.retries == 1
    ref = _fresh_solution(m, b, E0 * 1e4)
    ref.axpy(-1.0, u)
    assert ref.norm() <= 1e-8 * u.norm()


def test_gamg_on_several_ranks_takes_the_lean_galerkin_product_and_solves(comm):
    from petsc4py import PETSc

    from taoreg.fem.solver import ElasticSolver

    db = PETSc.Options()
    given = db.hasName("matptap_via")
    m, f = _model_and_rhs(comm)
    m.set_E(np.array([10.0, 30.0]))
    u = m.vec()
    m.solve(f, u)  # the factor's solution
    gamg = ElasticSolver(m.K, m.lm.owned_coords, prefix="gamgtest_", direct=False)
    try:
        if not given:
            assert db.hasName("matptap_via") == (comm.size > 1)
            assert comm.size == 1 or db.getString("matptap_via") == "allatonce"
        v = m.vec()
        its = gamg.solve(f, v)
        assert its > 1 and gamg.ksp.getPC().getType() == "gamg"
        v.axpy(-1.0, u)
        assert v.norm() <= 1e-7 * u.norm()
    finally:
        gamg.destroy()
        if not given and db.hasName("matptap_via"):
            db.delValue("matptap_via")


def test_a_chosen_galerkin_product_is_kept(comm):
    from petsc4py import PETSc

    from taoreg.fem.solver import ElasticSolver

    db = PETSc.Options()
    db.setValue("matptap_via", "scalable")
    try:
        m, _ = _model_and_rhs(comm)
        m.set_E(np.array([10.0, 30.0]))
        ElasticSolver(m.K, m.lm.owned_coords, prefix="gamgtest2_", direct=False).destroy()
        assert db.getString("matptap_via") == "scalable"
    finally:
        db.delValue("matptap_via")


def test_a_failed_factorization_says_what_mumps_said(comm, petsc_options):
    from taoreg.errors import SolverError
    from tests.helpers.meshes import box_mesh

    # MUMPS's working memory capped at 1 MB per process: the factorization fails
    petsc_options(elast_pc_factor_mat_solver_type="mumps", elast_mat_mumps_icntl_23="1")
    m = model(comm, on_rank0(comm, box_mesh, (10, 10, 10)), fixed=lambda ms: ms.points[:, 2] < 1e-9)
    m.set_E([1.0])
    f, u = m.vec(), m.vec()
    f.set(1.0)
    with pytest.raises(SolverError, match=r"DIVERGED_PCSETUP_FAILED \(MUMPS INFOG\(1\) = -\d+, INFOG\(2\) = \d+\)") as e:
        m.solve(f, u)
    assert e.value.collective
    m.destroy()


def test_refresh_refactors_once_for_a_batch_of_solves(comm):
    m, f, u = _solved(comm)
    s = m.solver
    s.lag(True, max_its=1000)  # the old factor would be kept
    m.set_E([10.0, 36.0])
    rebuilds = s.rebuilds
    assert s.refresh(m.stiffness.coefficients) and s.rebuilds == rebuilds + 1
    assert not s.refresh(m.stiffness.coefficients)  # already this K's
    u.set(0.0)
    assert m.solve(f, u) <= 2  # CG with the exact factor
    s.lag(False)
    assert not s.refresh(m.stiffness.coefficients)  # outside a lagged phase every new K is factorized anyway


def test_the_factor_memory_model():
    # the fit's reference point (0.46 GB at 61,791 dofs) and its growth, faster than n
    assert 0.4e9 < predicted_factor_bytes(FACTOR_REFERENCE_DOFS) < 0.5e9
    small, large = predicted_factor_bytes(1e5), predicted_factor_bytes(1e6)
    assert 10 ** (4 / 3) * 0.95 < large / small < 10 ** 1.5
    assert predicted_factor_bytes(1e5, ranks=2) > small  # MUMPS needs more than CHOLMOD


def test_the_solver_is_chosen_by_memory(comm):
    ram = machine_memory(comm)
    assert ram > 1e8
    # counted once per machine: every rank here runs on this one
    assert ram == comm.allreduce(ram, op=MPI.MAX) == comm.allreduce(ram, op=MPI.MIN)
    direct, why = choose_direct(comm, 3000)
    assert direct and "fits" in why
    n = 1e5
    while predicted_factor_bytes(n, comm.size) < 0.5 * ram:
        n *= 1.5
    direct, why = choose_direct(comm, n)
    assert not direct and "exceeds 0.5" in why and "GAMG" in why
    assert choose_direct(comm, n, share=1.0)[0] == (predicted_factor_bytes(n, comm.size) <= ram)
    # the user's bound in tetrahedra wins over memory
    assert choose_direct(comm, n, max_tets=10, n_tets=5)[0]
    assert not choose_direct(comm, 3000, max_tets=10, n_tets=50)[0]


def test_the_model_takes_the_memory_rule(comm):
    from taoreg.fem.forward import ModelSettings

    m = model(comm, cube_with_organ(n=3) if comm.rank == 0 else None)
    assert m.direct and "fits" in m.solver_choice
    with pytest.raises(InputError, match="factor_memory_share must be in"):
        ModelSettings(factor_memory_share=1.5)
