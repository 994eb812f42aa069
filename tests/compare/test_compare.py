"""The comparison harness itself, on one tiny phantom case."""
import os

import numpy as np
import pytest
import SimpleITK as sitk

from taoreg import compare
from taoreg.compare import taoreg_runs
from taoreg.parallel import world
from taoreg.phantom.case import make_phantom


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    folder = str(tmp_path_factory.mktemp("case"))
    make_phantom(world(), folder, seed=0, scale=0.5, spacing=(1.5, 1.5, 2.0), h=3.0, n_landmarks=2,
                 log=lambda s: None)
    c = compare.load_case(folder)
    # landmarks exactly at reference voxel centres inside the prostate, where the true field is
    # known without interpolation: their moving positions are y + D_true(y)
    labels = sitk.GetArrayFromImage(c["reference_labels"])
    field = sitk.GetArrayFromImage(c["true_field"])
    z, y, x = np.nonzero(labels == compare.PROSTATE)
    pick = np.linspace(0, len(x) - 1, 5).astype(int)
    ref = np.array([c["reference_labels"].TransformIndexToPhysicalPoint((int(x[i]), int(y[i]), int(z[i])))
                    for i in pick])
    c["landmarks_reference"] = ref
    c["landmarks_moving"] = ref + field[z[pick], y[pick], x[pick]]
    return c


def test_identity_error_is_the_true_displacement(case):
    from taoreg.compare import baselines

    field, _ = baselines.identity(case["reference_image"])
    m = compare.evaluate(field, case)
    truth = np.linalg.norm(case["landmarks_moving"] - case["landmarks_reference"], axis=1)
    assert truth.max() > 0.05  # the prostate moved
    assert np.allclose(m["landmark_errors_mm"], truth, atol=1e-9)
    assert m["min_jacobian"] == pytest.approx(1.0) and m["folded_fraction"] == 0.0


def test_exact_field_scores_zero(case):
    m = compare.evaluate(case["true_field"], case)
    assert max(m["landmark_errors_mm"]) < 1e-9
    assert m["dense_prostate_mean_mm"] < 1e-12 and m["dense_prostate_max_mm"] < 1e-12


def test_tables_csv_and_plot(tmp_path, case):
    from taoreg.compare import baselines

    rows = []
    for seed in (1, 2):
        for method, field in (("identity", baselines.identity(case["reference_image"])[0]),
                              ("taoreg", case["true_field"])):
            m = compare.evaluate(field, case)
            m.update(case=seed, method=method, seconds=1.0)
            rows.append(m)
    text = compare.write_outputs(str(tmp_path), rows, ["identity", "taoreg"], [1, 2])
    assert "| all | average |" in text and "**0.00**" in text
    assert {"compare.csv", "compare.md", "compare.png"} <= set(os.listdir(tmp_path))
    lines = (tmp_path / "compare.csv").read_text().splitlines()
    assert len(lines) == 1 + 2 * 2 * 5  # header + cases x methods x landmarks


def test_command_line(tmp_path, taoreg_cli):
    r = taoreg_cli(["-compare_output", str(tmp_path), "-compare_seeds", "4", "-compare_scale", "0.5",
                    "-compare_truth_mesh_size", "5", "-compare_spacing", "1.5,1.5,2", "-compare_methods", "identity",
                    "-compare_landmarks", "2"], module="taoreg.compare")
    assert r.returncode == 0, r.stderr
    assert "| 4 | 1 |" in r.stdout
    r = taoreg_cli(["-compare_methods", "elastix"], module="taoreg.compare")
    assert r.returncode == 2 and "unknown method" in r.stderr


@pytest.mark.parametrize("code", [3, 2])
def test_a_run_stopped_early_is_scored_and_a_refused_one_is_an_error(tmp_path, monkeypatch, code):
    # exit 3: a solver failure, with the best result written (what a user gets); exit 2: bad input
    import subprocess

    out = tmp_path / "taoreg"
    out.mkdir()
    field = sitk.Image([4, 4, 4], sitk.sitkVectorFloat64, 3)
    sitk.WriteImage(field, str(out / "displacement.nii.gz"))
    done = subprocess.CompletedProcess([], code, stdout="taoreg: stopped early\n", stderr="taoreg: bad input\n")
    monkeypatch.setattr(taoreg_runs.subprocess, "run", lambda *a, **k: done)
    lines = []
    if code == 3:
        f, seconds = compare.run_taoreg(str(tmp_path), None, lines.append)
        assert f.GetSize() == (4, 4, 4) and seconds >= 0 and "stopped early" in lines[0]
    else:
        with pytest.raises(Exception, match="taoreg failed on .*bad input"):
            compare.run_taoreg(str(tmp_path), None, lines.append)


def test_the_neohookean_run_adds_its_material_and_writes_its_own_folder(tmp_path, monkeypatch):
    import subprocess

    out = tmp_path / "taoreg_neohookean"
    out.mkdir()
    sitk.WriteImage(sitk.Image([4, 4, 4], sitk.sitkVectorFloat64, 3), str(out / "displacement.nii.gz"))
    seen = []

    def run(cmd, **kw):
        seen.append(cmd)
        return subprocess.CompletedProcess(cmd, 0, stdout="", stderr="")

    monkeypatch.setattr(taoreg_runs.subprocess, "run", run)
    f, _ = compare.run_method("taoreg_neohookean", {"folder": str(tmp_path)}, "run.opts", print)
    cmd = seen[0]
    assert cmd[cmd.index("-taoreg_output") + 1] == str(out)
    # after the options file, so that it overrides the file's material
    assert cmd.index("-taoreg_material") > cmd.index("-options_file") and cmd[-1] == "neohookean"
    assert f.GetSize() == (4, 4, 4)
    compare.check_request(world(), ["taoreg", "taoreg_neohookean"], ["large"])  # both are known


def test_leave_one_out_scores_each_run_at_the_landmark_it_did_not_see(case, monkeypatch):
    import json

    from taoreg.compare import baselines
    from taoreg.imaging.landmarks import read_landmarks

    seen = []

    def run(folder, options, log, name, extra=()):
        out = os.path.join(folder, name)
        with open(os.path.join(out, "summary.json"), "w") as fh:
            json.dump(dict(map=dict(inverted_elements=len(seen), min_jacobian=0.5), E={"1": 10.0, "2": 30.0},
                           surface_rms_mm={"2": 0.4}, stop_reason="converged"), fh)
        moving_file, reference_file = extra[extra.index("-taoreg_landmark_pairs") + 1].split(",")
        seen.append((read_landmarks(moving_file)[0], read_landmarks(reference_file)[0]))
        return baselines.identity(case["reference_image"])  # error at landmark k: its whole displacement

    monkeypatch.setattr(taoreg_runs, "run_taoreg", run)  # as leave_one_out finds it
    m = compare.leave_one_out(case, "run.opts", print)
    mov, ref = case["landmarks_moving"], case["landmarks_reference"]
    assert m["runs"] == len(mov) == len(seen) and m["inverted_elements"] == len(mov) - 1
    for k, (pm, pr) in enumerate(seen):
        keep = [i for i in range(len(mov)) if i != k]
        assert np.allclose(pm, mov[keep]) and np.allclose(pr, ref[keep])
    assert np.allclose(m["landmark_errors_mm"], np.linalg.norm(mov - ref, axis=1), atol=1e-9)
    assert m["E_ratio"] == pytest.approx(3.0)
