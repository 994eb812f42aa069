"""Estimated loads on the mesh's outer boundary (`boundary_modes`): the outer surface's modes
and their consistent loads, the gradient with them (1 and 2 ranks), and a registration whose
motion comes from outside the mesh, which only they can explain (1 and 2 ranks alike)."""
import meshio
import numpy as np
import pytest

from taoreg.errors import InputError
from taoreg.inverse.gradcheck import taylor_test
from taoreg.inverse.setup import build
from taoreg.inverse.settings import RegistrationSettings
from taoreg.inverse.walls import boundary_basis, outer_surface, wall_matrices, wall_modes
from tests.helpers.cases import DIRECT1, finished
from tests.helpers.meshes import box_mesh, on_rank0

BONE = 5
TRUTH_E = {None: 10.0, 2: 20.0}
PUSH = np.array([0.3, 0.15, -0.4])  # kPa on the top face: a probe, the organs' neighbours above


def cube_on_bone():
    """A 12 mm cube of tissue (1) with a cubic organ (2) in its middle, standing on a slab of
    bone (5, z < 2 mm): its outer boundary is free but for the bone's."""
    def regions(c):
        return np.where(c[:, 2] < 2.0, BONE, np.where(np.all((c > 4.0) & (c < 8.0), axis=1), 2, 1))
    return box_mesh((6, 6, 6), (12.0,) * 3, regions=regions)


def top_push(mesh):
    """The consistent nodal loads (mN) of the traction PUSH on the cube's top face only: not in
    the span of the outer surface's smooth modes."""
    from taoreg.mesh.tetmesh import boundary_faces

    faces, _, outer = boundary_faces(mesh.tets, mesh.regions)
    top = faces[(outer < 0) & np.all(mesh.points[faces][:, :, 2] > 12.0 - 1e-9, axis=1)]
    nodes, _, M = wall_matrices(mesh.points, top)
    F = np.zeros_like(mesh.points)
    F[nodes] = (M @ np.ones(len(nodes)))[:, None] * PUSH
    return F


def pushed_organ(comm, mesh):
    """The organ's surface after the top push (the truth: E 10, the organ's 20), as a Surface
    on rank 0 (None elsewhere; collective, mesh on rank 0)."""
    from taoreg.fem.simulation import simulate
    from taoreg.inverse.surfaces import make_surface, organ_faces

    U = simulate(mesh, on_rank0(comm, top_push, mesh), comm=comm, fixed_labels=(BONE,), E0=TRUTH_E,
                 poisson=0.45).displacement
    if comm.rank:
        return None
    f = organ_faces(mesh, 2)
    return make_surface((mesh.points + U)[f].reshape(-1, 3), np.arange(f.size).reshape(-1, 3), source="pushed")


def test_outer_modes_are_orthogonal_smooth_and_integrate_to_the_traction():
    mesh = cube_on_bone()
    faces = outer_surface(mesh, (BONE,))
    bone = np.unique(mesh.tets[mesh.regions == BONE])
    assert len(faces) and not np.isin(faces, bone).all(axis=1).any()  # no face of the bone's
    nodes, v = wall_modes(mesh.points, faces, 6)
    _, _, M = wall_matrices(mesh.points, faces)
    area = M.sum()
    assert area == pytest.approx(144.0 + 4 * 12.0 * 10.0)  # the top and the sides above the bone
    np.testing.assert_allclose(v.T @ M @ v, area * np.eye(6), atol=1e-8 * area)  # orthogonal, unit RMS
    np.testing.assert_allclose(v[:, 0], 1.0)  # mode 0: uniform
    none = np.zeros(len(mesh.points), dtype=bool)
    B, terms = boundary_basis(mesh, faces, none, 6)
    assert B.shape == (3 * len(mesh.points), 18) and terms[:4] == [("outer", "mode0 x"), ("outer", "mode0 y"),
                                                                   ("outer", "mode0 z"), ("outer", "mode1 x")]
    t = np.array([0.7, -1.1, 2.0])
    F = (B[:, :3] @ t).reshape(-1, 3)  # a uniform traction t: its loads sum to t times the area
    np.testing.assert_allclose(F.sum(axis=0), t * area, rtol=1e-12)
    for k in range(1, 6):  # the other modes carry no net force (orthogonal to the constant)
        assert np.abs((B[:, 3 * k:3 * k + 3] @ t).reshape(-1, 3).sum(axis=0)).max() < 1e-9 * area
    fixed = np.zeros(len(mesh.points), dtype=bool)
    fixed[bone] = True
    Bf, _ = boundary_basis(mesh, faces, fixed, 6)
    assert np.abs(Bf.toarray().reshape(len(mesh.points), 3, -1)[fixed]).max() == 0.0
    assert np.abs(Bf.toarray().reshape(len(mesh.points), 3, -1)[~fixed]).max() > 0.0


def setup_on_bone(comm, **kw):
    mesh = on_rank0(comm, cube_on_bone)
    ref = on_rank0(comm, dict, {2: pushed_organ(comm, mesh)})
    settings = RegistrationSettings().replace(fixed_labels=(BONE,), poisson=0.45, distance_spacing=0.5,
                                              distance_margin=4.0, loads="pressure", **kw)
    return build(comm, settings, mesh, ref)


@pytest.mark.mpi
@pytest.mark.parametrize("penalty, energy", [(0.0, 0.0), (0.3, 0.05)])
def test_taylor_remainder_with_boundary_modes_is_second_order(comm, penalty, energy):
    from tests.inverse.test_gradient import perturbed_point

    # one pressure mode: the cubic organ's next ones are degenerate, so any basis of them
    s = setup_on_bone(comm, pressure_modes=1, boundary_modes=4, force_penalty=penalty, energy_penalty=energy)
    loads = s.params.loads
    assert loads.n_params == 1 + 3 * 4 and loads.terms[:2] == [(2, "mode0"), ("outer", "mode0 x")]
    assert "a traction on the outer boundary in 4 mode(s), 13 load parameters" in loads.describe({})
    x, dx = perturbed_point(s)
    eps, rem, rates = taylor_test(s.problem, x, dx, eps0=0.01, steps=5)
    assert rem[0] > 1e-10 and np.all(rates >= 1.9), rates
    # the outer entries matter: their gradient is not zero
    g = x.duplicate()
    s.problem.objective_gradient(x, g)
    outer = comm.bcast(g.getArray(readonly=True)[s.params.n_E_local + 1:].copy() if comm.rank == 0 else None)
    assert np.abs(outer).max() > 1e-6


@pytest.mark.mpi
def test_gauss_newton_with_boundary_modes_is_JtJ_and_they_start_at_zero(comm):
    """The joint Gauss-Newton matrix (E, the pressure, the outer modes) against finite
    differences of the residuals; the initial guess (the reactions' least-squares fit) gives
    the outer modes nothing, the organ's wall sharing no node with the outer boundary."""
    from tests.inverse.test_gradient import fd_gauss_newton, perturbed_point

    s = setup_on_bone(comm, pressure_modes=1, boundary_modes=4)
    p = s.problem
    x0 = comm.bcast(s.x0.getArray(readonly=True).copy() if comm.rank == 0 else None)
    assert np.abs(x0[p.params.n_E + 1:]).max() < 1e-12 * abs(x0[p.params.n_E]) and len(x0) == p.params.n_E + 13
    x, _ = perturbed_point(s)
    n = p.params.n_E + p.params.loads.n_params
    H = p.gauss_newton(x, "all")
    assert H.shape == (n, n) == (14, 14)
    np.testing.assert_allclose(H, fd_gauss_newton(comm, s, x, n), rtol=1e-4, atol=1e-7 * np.abs(H).max())


def test_boundary_modes_explain_a_push_from_outside(comm):
    """The organ moves because the top of the cube is pushed: with its own uniform pressure
    alone, the fit throws E to a bound and stays millimetres off; with 4 outer modes it
    matches far better with E near the truth's."""
    import taoreg

    mesh = cube_on_bone()
    ref = {2: pushed_organ(comm, mesh)}
    out = {}
    for modes in (0, 4):
        r = taoreg.register(mesh, ref, fixed_labels=(BONE,), poisson=0.45, pressure_modes=1, boundary_modes=modes,
                            distance_spacing=0.5, distance_margin=4.0, log=lambda text: None)
        out[modes] = r.summary
    before, without, with_ = (out[0]["surface_rms_before_mm"]["2"], out[0]["surface_rms_mm"]["2"],
                              out[4]["surface_rms_mm"]["2"])
    assert before > 0.25 and without > 0.5 * before  # the organ's pressure cannot move it so
    assert with_ < without / 4, (without, with_)
    assert "outer_traction_kPa" not in out[0] and len(out[4]["outer_traction_kPa"]) == 12
    E = out[4]["E"]["2"]
    assert 1.5 * 0.1 < E < 0.5 * 1e4 and abs(E / TRUTH_E[2] - 1) < 0.5, E  # not at a bound; near the truth's


def test_one_and_two_ranks_agree_with_boundary_modes(comm, tmp_path, taoreg_cli):
    mesh = cube_on_bone()
    meshio.write(tmp_path / "cube.vtu", meshio.Mesh(mesh.points, [("tetra", mesh.tets)],
                                                    cell_data={"region": [mesh.regions]}))
    s = pushed_organ(comm, mesh)
    meshio.write(tmp_path / "organ.stl", meshio.Mesh(s.vertices, [("triangle", s.triangles)]))
    args = ["-taoreg_moving_mesh", str(tmp_path / "cube.vtu"), "-taoreg_reference_surfaces",
            f"2:{tmp_path / 'organ.stl'}", "-taoreg_fixed_labels", str(BONE), "-taoreg_poisson", "0.45",
            "-taoreg_pressure_modes", "1", "-taoreg_boundary_modes", "4", "-taoreg_distance_spacing", "0.5",
            "-taoreg_distance_margin", "4"] + DIRECT1
    runs = {}
    for ranks in (1, 2):
        folder = tmp_path / f"r{ranks}"
        r = taoreg_cli(args + ["-taoreg_output", str(folder)], ranks=ranks)
        runs[ranks] = finished(r, folder)
        assert "a traction on the outer boundary in 4 mode(s)" in r.stdout
    s1, s2 = runs[1], runs[2]
    assert s2["ranks"] == 2 and s2["objective"] == pytest.approx(s1["objective"], rel=1e-4)
    assert s2["E"]["2"] == pytest.approx(s1["E"]["2"], rel=1e-4)
    for term, t in s1["outer_traction_kPa"].items():
        assert s2["outer_traction_kPa"][term] == pytest.approx(t, rel=1e-3, abs=1e-6)


@pytest.mark.parametrize("changes, message", [
    (dict(loads="nodal"), "`boundary_modes` needs `loads` pressure (got nodal)"),
    (dict(loads="traction"), "`boundary_modes` needs `loads` pressure (got traction)"),
    (dict(fix_outer_boundary=True), "`boundary_modes` loads the outer boundary, which `fix_outer_boundary` fixes"),
    (dict(boundary_modes=-1), "`boundary_modes` must be"),
])
def test_boundary_modes_need_pressure_loads_and_a_free_boundary(changes, message):
    with pytest.raises(InputError) as e:
        RegistrationSettings().replace(**{"boundary_modes": 3, **changes})
    assert e.value.marked.startswith(message) and e.value.collective, e.value.marked


def test_the_selection_keeps_the_outer_boundary_when_the_push_comes_from_outside(comm):
    """The same push from outside, the walls chosen from the data (load_selection, a contour
    uncertainty to weigh the residuals by): the outer boundary is loaded, and the fit is as
    good as with the outer modes named by hand."""
    import taoreg

    mesh = cube_on_bone()
    ref = {2: pushed_organ(comm, mesh)}
    r = taoreg.register(mesh, ref, fixed_labels=(BONE,), poisson=0.45, pressure_modes=1, boundary_modes=4,
                        distance_spacing=0.5, distance_margin=4.0, contour_uncertainty=0.02,
                        log=lambda text: None)
    modes = r.summary["load_selection"]["modes"]
    assert modes["outer"] > 0, modes
    assert r.summary["surface_rms_mm"]["2"] < 0.25 * r.summary["surface_rms_before_mm"]["2"]
