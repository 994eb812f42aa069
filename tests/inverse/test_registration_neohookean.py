"""Finite strain end to end on the phantom case: TAO's gradient test, and a registration on 1
and 2 ranks."""
import pytest

from tests.helpers.cases import DIRECT1, finished, summary


def test_neohookean_tao_test_gradient_agrees(case, taoreg_cli, tmp_path):
    r = taoreg_cli(case + ["-taoreg_material", "neohookean", "-taoreg_loads", "pressure", "-taoreg_pressure_modes", "1",
                           "-tao_test_gradient", "-taoreg_alternate", "0", "-taoreg_alternate_cycles", "1",
                           "-tao_max_it", "1", "-taoreg_output", str(tmp_path / "out")] + DIRECT1)
    finished(r, tmp_path / "out")
    ratios = [float(l.split("||G - Gfd||/||G|| =")[1].split(",")[0])
              for l in r.stdout.splitlines() if "2-norm ||G - Gfd||/||G||" in l]
    assert len(ratios) >= 1 and max(ratios) < 1e-4, ratios


def test_neohookean_registration_one_and_two_ranks(case, taoreg_cli, tmp_path):
    """Finite strain end to end: the organs matched, no element folded, the same answer on 2 ranks."""
    args = case + ["-taoreg_material", "neohookean", "-taoreg_loads", "pressure", "-taoreg_pressure_modes", "1",
                   "-taoreg_alternate_cycles", "2"] + DIRECT1
    r1 = taoreg_cli(args + ["-taoreg_output", str(tmp_path / "one")])
    finished(r1, tmp_path / "one")
    r2 = taoreg_cli(args + ["-taoreg_output", str(tmp_path / "two")], ranks=2)
    finished(r2, tmp_path / "two")
    s1, s2 = summary(tmp_path / "one"), summary(tmp_path / "two")
    for organ, rms in s1["surface_rms_mm"].items():
        assert rms < 0.5 * s1["surface_rms_before_mm"][organ], organ
    assert s1["inverted_elements"] == 0 and s1["min_jacobian"] > 0
    assert s1["material"] == "neohookean" and s1["newton_iterations"] > 0
    assert s2["objective"] == pytest.approx(s1["objective"], rel=1e-4)
    for k in s1["E"]:
        assert s2["E"][k] == pytest.approx(s1["E"][k], rel=1e-4)
