"""The neo-Hookean model's Newton solve: continuation reaches the equilibrium, a load beyond
reach is one error (the element's kernels: test_neohookean)."""
import numpy as np
import pytest


def stretched_cube(comm, load=6.0):
    """A neo-Hookean cube (organ inside), its bottom fixed, its top face pulled up by `load`
    mN per node: strains of tens of percent.  (model, f) with E set."""
    from taoreg.fem.hyperelastic import HyperelasticModel

    from tests.helpers.meshes import cube_with_organ, on_rank0

    mesh = on_rank0(comm, cube_with_organ)
    fixed = F = None
    if comm.rank == 0:
        z = mesh.points[:, 2]
        fixed = z < 1e-9
        F = np.zeros_like(mesh.points)
        F[z > z.max() - 1e-9, 2] = load
    m = HyperelasticModel(comm, mesh, fixed, {None: 0.3})
    m.set_moduli(np.array([10.0, 20.0]))
    f = m.vec()
    m.scatter_nodal(F, out=f)
    return m, f


def relative_residual(m, u, f):
    r = m.vec()
    m.internal_force(u, r)
    r.axpy(-1.0, f)
    m.zero_fixed(r)
    return r.norm() / f.norm()


@pytest.mark.mpi
def test_continuation_reaches_the_equilibrium_newton_alone_does_not(comm, petsc_options):
    """With Newton held to 3 iterations a solve from rest at the full load fails; the
    continuation's shorter load steps each converge in that many and reach the same state as
    an unrestricted Newton solve."""
    m, f = stretched_cube(comm)
    u = m.vec()
    m.solve(f.copy(), u)
    assert m.newton_solves == 1 and m.newton_iterations > 3  # one solve, more than 3 iterations
    assert relative_residual(m, u, f) < 1e-9
    lin = m.vec()
    m.solve_linear(f.copy(), lin)
    lin.axpy(-1.0, u)
    assert lin.norm() > 0.05 * u.norm()  # a nonlinear state
    U = m.gather_nodal(u)  # in file order: another model may number the dofs otherwise on 2 ranks
    m.destroy()

    petsc_options(hyper_snes_max_it="3")
    m2, f2 = stretched_cube(comm)
    u2 = m2.vec()
    m2.solve(f2.copy(), u2)
    assert m2.newton_solves > 2  # the full step failed, shorter ones succeeded
    assert relative_residual(m2, u2, f2) < 1e-9
    U2 = m2.gather_nodal(u2)
    close = comm.bcast(bool(np.linalg.norm(U2 - U) < 1e-8 * np.linalg.norm(U)) if comm.rank == 0 else None, root=0)
    assert close
    m2.destroy()


@pytest.mark.mpi
def test_loads_beyond_reach_are_one_clear_error(comm, petsc_options):
    """Newton held to one iteration reaches no equilibrium of a large load at any step:
    NoEquilibrium, which the registration turns into a rejected trial point."""
    from taoreg.errors import NoEquilibrium

    petsc_options(hyper_snes_max_it="1")
    m, f = stretched_cube(comm, load=20.0)
    with pytest.raises(NoEquilibrium, match="not reached"):
        m.solve(f, m.vec())
    m.destroy()
