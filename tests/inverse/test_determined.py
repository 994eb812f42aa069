"""Whether the data determine an estimate (taoreg.inverse.determined): the rule, what the console
and summary.json say of an undetermined E, and the refit that holds it at E0 (also resumed, in
the library and from the command line's checkpoint on 2 ranks)."""
import json
import math

import pytest

from taoreg.inverse import determined
from taoreg.inverse.determined import reason
from taoreg.inverse.register import register_mesh
from tests.helpers.meshes import ball_surface, cube_with_organ, on_rank0



def test_the_rule_at_a_bound_and_with_a_large_sd():
    assert reason(28.5, 1.5, 0.1, 1e4) is None  # determined
    assert reason(0.1, 0.001, 0.1, 1e4) == "at the lower bound 0.1 kPa"
    assert reason(0.1 * 1.009, 0.001, 0.1, 1e4) == "at the lower bound 0.1 kPa"  # within 1% in log E
    assert reason(0.1 * 1.02, 0.001, 0.1, 1e4) is None
    assert reason(1e4 / 1.005, 1.0, 0.1, 1e4) == "at the upper bound 1e+04 kPa"
    assert reason(8.0, 12.0, 0.1, 1e4) == "sd 12 ≥ E 8 kPa"
    assert reason(8.0, 8.0) == "sd 8 ≥ E 8 kPa" and reason(8.0, 7.9) is None  # no bounds: sd alone
    assert reason(8.0, math.nan, 0.1, 1e4) == reason(8.0, None) == "no finite standard deviation"
    # Poisson ratios: within 1% of the range [0, 0.49] of a bound (0 has no log)
    assert reason(0.0, 0.01, 0.0, 0.49, kind="nu") == "at the lower bound 0"
    assert reason(0.488, 0.01, 0.0, 0.49, kind="nu") == "at the upper bound 0.49"
    assert reason(0.45, 0.01, 0.0, 0.49, kind="nu") is None
    assert reason(0.2, 0.3, 0.0, 0.49, kind="nu") == "sd 0.3 ≥ nu 0.2"
    assert determined.estimate_text("prostate", 28.5, 1.5, None) == "prostate 28.5 ± 1.5 kPa"
    assert (determined.estimate_text("bladder", 0.1, math.nan, "at the lower bound 0.1 kPa") ==
            "bladder not determined by these data (at the lower bound 0.1 kPa)")


def test_the_report_says_what_the_summary_says():
    from types import SimpleNamespace

    from taoreg.imaging import report

    # 0.1 ± 0.01 passes the sd test alone, but the summary knows it sits at its lower bound
    reg = SimpleNamespace(organs=(2,), estimated=(2,), E={1: 10.0, 2: 0.1}, E_sd={2: 0.01},
                          summary=dict(undetermined={"2": "at the lower bound 0.1 kPa"}))
    line = [t for t, _ in report.summary_lines(reg, {2: "prostate"}) if t.startswith("prostate")][0]
    assert line.endswith("not identifiable")
    reg.summary = dict(undetermined={})
    line = [t for t, _ in report.summary_lines(reg, {2: "prostate"}) if t.startswith("prostate")][0]
    assert line.endswith("± 0.01")


def tiny(comm, **changes):
    """A cube organ pressed towards a ball: no pressure makes the cube a ball, and its E runs
    to the lower bound (0.1 kPa) on the way: not determined by these data."""
    mesh = on_rank0(comm, cube_with_organ)
    ball = on_rank0(comm, ball_surface, (6.3, 5.8, 6.1), 2.9)
    lines = []
    reg = register_mesh(mesh, None if ball is None else {2: ball}, comm=comm, fix_outer_boundary=True,
                        distance_spacing=0.5, alternate_cycles=3, label_names={2: "cube"},
                        log=lambda t: lines.append(str(t)), **changes)
    return reg, lines


@pytest.mark.mpi
def test_an_E_at_its_bound_is_reported_undetermined(comm):
    reg, lines = tiny(comm)
    s = json.loads(json.dumps(reg.summary))  # as summary.json holds it
    assert s["E"]["2"] == pytest.approx(0.1)
    assert s["determined"] == {"2": False} and s["undetermined"] == {"2": "at the lower bound 0.1 kPa"}
    assert s["E_sd"] == {"2": None} and s["held"] == []
    end = [l for l in lines if l.startswith("taoreg: objective")][0]
    assert end.endswith("; E cube not determined by these data (at the lower bound 0.1 kPa)"), end
    assert "±" not in end and not any("refit" in l for l in lines)


@pytest.mark.mpi
def test_refit_holds_the_undetermined_E_at_E0_and_fits_the_rest(comm):
    reg, lines = tiny(comm, undetermined="refit")
    s = reg.summary
    assert s["E"]["2"] == 10.0 and s["held"] == [2]  # E0, the tissue's
    assert s["determined"] == {"2": False} and s["E_sd"] == {"2": None}
    said = [l for l in lines if "refit 1" in l]
    assert len(said) == 1 and "cube (at the lower bound 0.1 kPa)" in said[0] and "E0" in said[0]
    assert not any("refit 2" in l for l in lines)  # nothing new to leave out
    end = [l for l in lines if l.startswith("taoreg: objective")][0]
    assert end.endswith("E cube not determined by these data (at the lower bound 0.1 kPa), held at 10 kPa"), end
    # the refit optimized the loads on: the history goes on after the first fit, E held throughout
    refit = [h for h in reg.history if h.get("held")]
    assert refit and all(h["E"][2] == 10.0 for h in refit) and refit[-1]["objective"] < refit[0]["objective"]


@pytest.mark.mpi
def test_a_run_resumed_in_its_refit_holds_what_the_refit_held(comm):
    states = []
    tiny(comm, undetermined="refit", on_phase_end=states.append)
    during = next((st for st in states if st is not None and st.history[-1].get("held")), None)
    assert comm.bcast(during is not None)
    reg, lines = tiny(comm, undetermined="refit", resume=during)
    assert reg.summary["held"] == [2] and reg.E[2] == 10.0
    assert not any("refit 2" in l for l in lines)


def test_the_command_line_refits_and_resumes_its_checkpoint_on_two_ranks(tmp_path, taoreg_cli):
    import h5py
    import meshio

    from tests.helpers.cases import finished, summary

    m, ball = cube_with_organ(), ball_surface((6.3, 5.8, 6.1), 2.9)
    meshio.write(tmp_path / "cube.vtu", meshio.Mesh(m.points, [("tetra", m.tets)], cell_data={"region": [m.regions]}))
    meshio.write(tmp_path / "ball.stl", meshio.Mesh(ball.vertices, [("triangle", ball.triangles)]))
    args = ["-taoreg_moving_mesh", str(tmp_path / "cube.vtu"), "-taoreg_reference_surfaces",
            f"2:{tmp_path / 'ball.stl'}", "-taoreg_fix_outer_boundary", "-taoreg_distance_spacing", "0.5",
            "-taoreg_alternate_cycles", "3", "-taoreg_undetermined", "refit"]
    r = taoreg_cli(args + ["-taoreg_output", str(tmp_path / "one")])
    finished(r, tmp_path / "one")
    assert summary(tmp_path / "one")["held"] == [2] and "refit 1: left out" in r.stdout
    with h5py.File(tmp_path / "one" / "checkpoint.h5") as h5:
        assert json.loads(h5["history"][()])[-1]["held"] == [[0, "at the lower bound 0.1 kPa"]]
    r = taoreg_cli(args + ["-taoreg_output", str(tmp_path / "two"), "-taoreg_restart",
                           str(tmp_path / "one" / "checkpoint.h5")], ranks=2)
    finished(r, tmp_path / "two")
    s = summary(tmp_path / "two")
    assert s["held"] == [2] and s["E"]["2"] == 10.0 and s["undetermined"] == {"2": "at the lower bound 0.1 kPa"}
