"""Registration end to end on the phantom: recovery without an inverse crime, the alternating
history, bounds, and 1 rank against 2 (what the data identify: test_identification.py)."""
import h5py
import meshio
import numpy as np
import pytest

from tests.helpers.cases import DIRECT1, P, finished, summary


def test_recovery_on_a_coarser_mesh_one_and_two_ranks(case, tmp_path, taoreg_cli):
    args = case + ["-taoreg_alternate_cycles", "4", "-taoreg_rms_tol", "0"] + DIRECT1
    r1 = taoreg_cli(args + ["-taoreg_output", str(tmp_path / "one")])
    finished(r1, tmp_path / "one")
    r2 = taoreg_cli(args + ["-taoreg_output", str(tmp_path / "two")], ranks=2)
    finished(r2, tmp_path / "two")
    s1, s2 = summary(tmp_path / "one"), summary(tmp_path / "two")
    before = max(s1["surface_rms_before_mm"].values())
    assert before > 1.0  # the bladder moved by millimetres
    for organ, rms in s1["surface_rms_mm"].items():
        assert rms < 0.1 * 1.0, (organ, rms)  # below 10% of the distance-map spacing (1 mm)
    assert s2["ranks"] == 2
    assert s2["objective"] == pytest.approx(s1["objective"], rel=1e-4)
    for k in s1["E"]:
        assert s2["E"][k] == pytest.approx(s1["E"][k], rel=1e-4)
    # one line per iteration, with the objective and the RMS distance in mm
    lines = [l for l in r1.stdout.splitlines() if " it " in l]
    assert len(lines) == s1["iterations"] + len(s1["phases"]) and "mm" in lines[-1]
    # the outputs ParaView and h5py read
    m = meshio.read(tmp_path / "one" / "result.xdmf")
    assert m.point_data["displacement"].shape == (len(m.points), 3)
    with h5py.File(tmp_path / "one" / "result.h5") as h5:
        assert h5["history/objective"].shape[0] == len(lines)
        assert list(h5["parameters/labels"][:]) == [1, 2, 3, 4, 5]
    for key in ("E", "objective", "surface_rms_mm", "iterations", "forward_solves", "adjoint_solves",
                "time_s", "ranks"):
        assert key in s1
    assert s1["forward_solves"] >= s1["iterations"]


def test_history_alternates_and_E_stays_in_bounds(case, tmp_path, taoreg_cli):
    out = tmp_path / "alt"
    r = taoreg_cli(case + ["-taoreg_alternate_cycles", "3", "-taoreg_alternate_its", "3",
                           "-taoreg_E_min", "9", "-taoreg_E_max", "10.5", "-taoreg_rms_tol", "0",
                           "-taoreg_alternate_rtol", "0", "-taoreg_output", str(out)] + DIRECT1)
    finished(r, out)
    with h5py.File(out / "result.h5") as h5:
        phase = [p.decode() for p in h5["history/phase"][:]]
        cycle = h5["history/cycle"][:]
        E = h5["history/E"][:]
        labels = list(h5["history/E_labels"][:])
    # F then E in every cycle, at most 3 iterations each (plus the start of each phase)
    runs = [phase[0]]
    for p in phase[1:]:
        if p != runs[-1]:
            runs.append(p)
    assert runs == ["F", "E"] * 3
    assert sorted(set(cycle)) == [1, 2, 3]
    for organ in (P.PROSTATE, P.BLADDER, P.RECTUM):
        col = E[:, labels.index(organ)]
        assert np.all(col >= 9 - 1e-12) and np.all(col <= 10.5 + 1e-12)
    assert np.all(E[:, labels.index(P.TISSUE)] == 10.0)  # the tissue keeps E0
    s = summary(out)
    assert [p["phase"] for p in s["phases"]] == ["F", "E"] * 3


def test_a_phase_ends_when_its_gradient_dropped_by_gttol(case, tmp_path, taoreg_cli):
    # the alternating phases stop once their projected gradient fell 1000-fold (phase.PHASE_GTTOL)
    from taoreg.inverse.phase import PHASE_GTTOL

    args = case + ["-taoreg_alternate_cycles", "2", "-taoreg_alternate_its", "10", "-taoreg_rms_tol", "0",
                   "-taoreg_alternate_rtol", "0"] + DIRECT1
    reasons = {}
    for name, extra in (("default", []), ("off", ["-tao_gttol", "0"])):
        out = tmp_path / name
        r = taoreg_cli(args + extra + ["-taoreg_output", str(out)])
        finished(r, out)
        s = summary(out)
        reasons[name] = [p["reason"] for p in s["phases"]]
        with h5py.File(out / "result.h5") as h5:
            key = list(zip([p.decode() for p in h5["history/phase"][:]], h5["history/cycle"][:]))
            gnorm = h5["history/gradient_norm"][:]
        for p in s["phases"]:
            g = gnorm[[k == (p["phase"], p["cycle"]) for k in key]]
            if p["reason"] == "CONVERGED_GTTOL":
                assert g[-1] <= PHASE_GTTOL * g[0] < g[-2]
            elif name == "default" and p["reason"] == "DIVERGED_MAXITS":
                assert g[-1] > PHASE_GTTOL * g[0]  # it would have ended earlier otherwise
    assert "CONVERGED_GTTOL" in reasons["default"]
    assert "CONVERGED_GTTOL" not in reasons["off"]


@pytest.fixture
def tiny(tmp_path):
    """A 12 mm cube with a cubic organ, and a ball as the organ's reference surface, as files."""
    from tests.helpers.meshes import ball_surface, cube_with_organ

    m = cube_with_organ()
    meshio.write(tmp_path / "cube.vtu", meshio.Mesh(m.points, [("tetra", m.tets)],
                                                    cell_data={"region": [m.regions]}))
    s = ball_surface((6.3, 5.8, 6.1), 2.9)
    meshio.write(tmp_path / "ball.stl", meshio.Mesh(s.vertices, [("triangle", s.triangles)]))
    return ["-taoreg_moving_mesh", str(tmp_path / "cube.vtu"), "-taoreg_reference_surfaces",
            f"2:{tmp_path / 'ball.stl'}", "-taoreg_fix_outer_boundary", "-taoreg_distance_spacing", "0.5",
            "-taoreg_output", str(tmp_path / "out")]


def test_tao_test_gradient_agrees(tiny, taoreg_cli):
    # one joint cycle: later cycles start within the distance map's grid cell of the target, where
    # its trilinear interpolation makes finite differences of Phi meaningless
    r = taoreg_cli(tiny + ["-tao_test_gradient", "-taoreg_alternate", "0", "-taoreg_alternate_cycles", "1",
                           "-tao_max_it", "1", "-taoreg_E0", "10,2:20"])
    finished(r, tiny[tiny.index("-taoreg_output") + 1])
    ratios = [float(l.split("||G - Gfd||/||G|| =")[1].split(",")[0])
              for l in r.stdout.splitlines() if "2-norm ||G - Gfd||/||G||" in l]
    assert len(ratios) >= 2
    assert max(ratios) < 1e-5, ratios


def test_undetermined_scale_is_refused(tiny, taoreg_cli):
    r = taoreg_cli(tiny + ["-taoreg_estimate_labels", "1,2"])
    assert r.returncode == 2
    assert "includes the tissue label" in r.stderr or "scale of E and F is not determined" in r.stderr
    r = taoreg_cli(tiny + ["-taoreg_tissue_label", "2", "-taoreg_estimate_labels", "1,2"])
    assert r.returncode == 2 and "tissue label" in r.stderr


def test_forward_options_unused_in_registration(tiny, taoreg_cli):
    r = taoreg_cli(tiny + ["-taoreg_pressure", "2:1"])
    assert r.returncode == 2 and "-taoreg_pressure was given but is not used" in r.stderr


def test_zero_initial_forces_and_area_weights(tiny, taoreg_cli, tmp_path):
    # the initial forces are those of the nodal loads; a uniform pressure could not make the cube a ball
    r = taoreg_cli(tiny + ["-taoreg_loads", "nodal", "-taoreg_init", "zero", "-taoreg_weights", "area",
                           "-taoreg_alternate_cycles", "3"])
    s = finished(r, tmp_path / "out")
    assert s["surface_rms_mm"]["2"] < s["surface_rms_before_mm"]["2"] / 5
    assert s["stop_reason"]


def test_an_enormous_penalty_is_a_run_not_a_traceback(tiny, taoreg_cli):
    # alpha = 1e300 overflowed in the penalty once: now the loads stay at zero and the run ends
    r = taoreg_cli(tiny + ["-taoreg_loads", "nodal", "-taoreg_force_penalty", "1e300", "-taoreg_alternate_cycles", "2"])
    s = finished(r, tiny[tiny.index("-taoreg_output") + 1])
    assert "Traceback" not in r.stderr and s["surface_rms_mm"]["2"] == pytest.approx(s["surface_rms_before_mm"]["2"])


@pytest.mark.parametrize("edit,message", [
    (lambda p: p + [1000.0, 0.0, 0.0], r"reference surface 2:ball lies 994.8 mm from the mesh's region 2 \(prostate\) "
                                       r"\(boxes do not overlap\): are both in mm, in the same frame\?$"),
    (lambda p: p * 1e-3, r"reference surface 2:ball is 1448 times larger than the mesh's region 2 \(prostate\) "
                         r"\(bounding-box diagonals 10.03 mm and 0.006928 mm; one organ's differ by at most a "
                         r"factor 5\): are both in mm\?$"),
    (lambda p: p * 1e30, r"mesh cube: coordinates reach 1.2e\+31 mm, beyond 100000 mm \(100 m\) of the origin: "
                         r"are they in mm\?$"),
], ids=["1000 mm away", "metres", "1e30"])
def test_a_mesh_elsewhere_than_its_surfaces_is_refused_by_the_library(edit, message):
    """The check of the placement is in register_mesh (surface_roles, on rank 0), so that the
    library refuses what the command line does: a reference surface whose box misses its
    region's, of another size (metres against mm), or absurd coordinates."""
    import taoreg
    from taoreg.errors import InputError
    from tests.helpers.meshes import ball_surface, cube_with_organ

    mesh = cube_with_organ()
    mesh.points = edit(mesh.points)
    mesh.source = "cube"
    with pytest.raises(InputError, match=message):
        taoreg.register(mesh, {2: ball_surface((6.3, 5.8, 6.1), 2.9)}, loads="nodal", fix_outer_boundary=True,
                        label_names={2: "prostate"}, log=lambda text: None)


def test_the_library_prints_warnings_on_stderr_and_escapes_control_characters(capsys):
    """register_mesh's default log: progress lines on stdout, warnings and why the result is
    not valid (taoreg.errors.Alert) on stderr, one line each with a newline or an ESC in a
    label name escaped."""
    import taoreg
    from taoreg.errors import Alert
    from tests.helpers.meshes import ball_surface, cube_with_organ

    ball = ball_surface((6.0, 6.0, 6.0), 5.5)  # reached only by folding the tissue
    lines = []
    for log in (None, lines.append):
        taoreg.register(cube_with_organ(), {2: ball}, loads="nodal", fix_outer_boundary=True, distance_spacing=0.5,
                        alternate_cycles=3, label_names={2: "pro\x1bst\nate"}, log=log)
    out, err = capsys.readouterr()
    assert "\x1b" not in out + err and all(l.startswith("taoreg: ") for l in (out + err).splitlines())
    assert " it " in out and "pro\\x1bst\\nate" in out and "WARNING" not in out and "stopped" not in out
    assert [l.split(":")[1] for l in err.splitlines()] == [" stopped", " WARNING"]
    assert "elements of the map are inverted" in err
    # a log of one's own gets the lines as they are, the Alerts marked
    alerts = [l for l in lines if isinstance(l, Alert)]
    assert len(alerts) == 2 and alerts[1].startswith("taoreg: WARNING: ") and "pro\x1bst\nate" in "".join(lines)


def test_a_point_without_equilibrium_is_said_in_plain_words(comm, monkeypatch):
    """The stop reason when the optimizer's point has no equilibrium (a finite-strain model)."""
    from taoreg.errors import NoEquilibrium
    from tests.inverse.test_gradient import perturbed_point, tiny_setup

    s = tiny_setup(comm, loads="pressure", material="neohookean")

    def no_equilibrium(*args, **kwargs):
        raise NoEquilibrium("not reached", collective=True)

    monkeypatch.setattr(s.problem.forward, "solve", no_equilibrium)
    x, _ = perturbed_point(s)
    with pytest.raises(NoEquilibrium, match=r"^the model reached no equilibrium under these loads and moduli \(the "
                                            r"optimizer's point\): more load than the material carries$"):
        s.problem.state_at(x)


def test_a_cycle_that_made_phi_worse_is_an_alert(comm):
    """Why the optimizer stopped without converging (a cycle made Phi worse) reaches the log
    as a taoreg.errors.Alert, which the command line prints also when quiet."""
    from taoreg.errors import Alert
    from taoreg.inverse.optimizer import Optimizer, OptimizerSettings
    from tests.inverse.test_gradient import tiny_setup

    s = tiny_setup(comm)
    lines = []
    opt = Optimizer(s.problem, OptimizerSettings(alternate_its=2, alternate_cycles=3, rms_tol=0.0), log=lines.append)
    real = opt._phase

    def phase(x, iset, name, cycle, max_it, joint=False):
        reason = real(x, iset, name, cycle, max_it, joint)
        if cycle == 2 and name == "E":  # as a damaged state would: the loads 5x what they were
            x.getArray()[s.params.n_E_local:] *= 5.0
        return reason

    opt._phase = phase
    opt.run(s.x0.copy())
    opt.destroy()
    alerts = [l for l in lines if isinstance(l, Alert)]
    assert len(alerts) == 1 and "cycle 2 made the objective worse" in alerts[0]
    assert not any(isinstance(l, Alert) for l in lines if " it " in l)  # progress lines are not
