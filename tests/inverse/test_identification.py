"""What the data identify, on phantom cases registered from a finer truth mesh: the passive
prostate's stiffness under the walls' pressures, and the tissue's Poisson ratio."""
import os

from tests.helpers.cases import DIRECT1, P, finished, make_case, summary


def test_passive_prostate_stiffness_is_identified(tmp_path_factory, taoreg_cli):
    """A uniform pressure on the bladder and rectum walls (the truth's loads, on a finer mesh);
    the prostate, 3x stiffer than the tissue, deforms only through them: its E / E_tissue is
    recovered within 10%, with a standard deviation, and a folded map is flagged."""
    folder = str(tmp_path_factory.mktemp("ident"))
    args = make_case(folder, 3.0, 4.0, {P.BLADDER: 40.0, P.RECTUM: 30.0})
    out = os.path.join(folder, "out")
    r = taoreg_cli(args + ["-taoreg_loads", "pressure", "-taoreg_force_labels", "3,4",
                           "-taoreg_estimate_labels", "2", "-taoreg_E0", "10,3:5,4:5",
                           "-taoreg_distance_spacing", "0.5", "-taoreg_output", out] + DIRECT1)
    finished(r, out)
    s = summary(out)
    ratio = s["E"]["2"] / s["E"]["1"]
    assert abs(ratio / 3.0 - 1) < 0.10, s["E"]
    assert 0 < s["E_sd"]["2"] < 0.1 * s["E"]["2"]
    for organ, p in ((P.BLADDER, 40.0), (P.RECTUM, 30.0)):  # the pressures, from the sizes of the shifts
        assert abs(s["pressure_kPa"][str(organ)]["mode0"] / p - 1) < 0.15, s["pressure_kPa"]
    # 40 kPa on walls of E = 5 kPa folds elements even in the truth: said, not reported as valid
    assert s["physically_valid"] == (s["inverted_elements"] == 0)
    if s["inverted_elements"]:
        assert "not physically valid" in s["stop_reason"] and "WARNING" in r.stderr and "WARNING" not in r.stdout


def test_tissue_poisson_ratio_is_identified(tmp_path_factory, taoreg_cli):
    """The truth's tissue is more compressible (nu 0.3) than its organs (0.45); registered
    from nu0 = 0.45 with a uniform pressure per wall (the truth's loads) and the tissue's nu
    estimated, nu comes back within 0.04 with a standard deviation that covers it, and the
    prostate's E ratio within 15%."""
    folder = str(tmp_path_factory.mktemp("nu"))
    args = make_case(folder, 3.0, 4.0, {P.BLADDER: 40.0, P.RECTUM: 30.0},
                     poisson={None: 0.3, P.PROSTATE: 0.45, P.BLADDER: 0.45, P.RECTUM: 0.45})
    out = os.path.join(folder, "out")
    r = taoreg_cli(args + ["-taoreg_loads", "pressure", "-taoreg_pressure_modes", "1", "-taoreg_force_labels", "3,4",
                           "-taoreg_estimate_labels", "2", "-taoreg_estimate_poisson", "1", "-taoreg_E0", "10,3:5,4:5",
                           "-taoreg_distance_spacing", "0.5", "-taoreg_output", out] + DIRECT1)
    finished(r, out)
    s = summary(out)
    assert s["estimated_poisson"] == [1] and "nu tissue" in r.stdout
    nu, sd = s["poisson"]["1"], s["poisson_sd"]["1"]
    assert abs(nu - 0.3) < 0.04 and 0 < sd and abs(nu - 0.3) < 3 * sd, (nu, sd)
    assert s["poisson"]["2"] == 0.45  # not estimated: as given
    assert abs(s["E"]["2"] / s["E"]["1"] / 3.0 - 1) < 0.15, s["E"]
