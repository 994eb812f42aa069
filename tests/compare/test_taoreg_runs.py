"""taoreg.compare.taoreg_runs: taoreg's runs through its command line (the subprocess
replaced), the options each run adds, and the leave-one-out runs of taoreg_pairs."""
import os

import numpy as np
import pytest
import SimpleITK as sitk

from taoreg import compare
from taoreg.compare import taoreg_runs
from taoreg.parallel import world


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


def test_the_extras_say_whether_the_prostate_E_was_determined(tmp_path):
    import json

    from taoreg.compare.table import UNDETERMINED_MARK, variant_table

    (tmp_path / "truth.json").write_text(json.dumps({"E": {"default": 10.0, "2": 30.0}}))
    base = dict(map=dict(inverted_elements=0, min_jacobian=0.5), E={"1": 10.0, "2": 0.1},
                surface_rms_mm={"2": 0.4}, stop_reason="converged")
    seen = []
    for extra in ({}, dict(determined={"2": True}), dict(determined={"2": False})):
        (tmp_path / "summary.json").write_text(json.dumps(dict(base, **extra)))
        seen.append(taoreg_runs.taoreg_extras(str(tmp_path), str(tmp_path))["E_determined"])
    assert seen == [None, True, False]  # None: a summary from before `determined`
    rows = [dict(variant="clean", method="taoreg", landmark_errors_mm=[1.0], dense_prostate_mean_mm=1.0,
                 **taoreg_runs.taoreg_extras(str(tmp_path), str(tmp_path)))]
    assert f"0.01{UNDETERMINED_MARK} (3.00)" in variant_table(rows, ["taoreg"], ["clean"])
    rows[0]["E_determined"] = True
    assert "| 0.01 (3.00) |" in variant_table(rows, ["taoreg"], ["clean"])
