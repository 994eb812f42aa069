"""From label images to results, end to end on a small phantom (serial command line)."""
import json
import os

import h5py
import numpy as np
import SimpleITK as sitk

from taoreg.imaging.landmarks import read_landmarks
from tests.helpers.cases import finished
from tests.helpers.cli import run_taoreg
from tests.helpers.phantoms import base


def test_phantom_outputs(phantom):
    names = set(os.listdir(phantom))
    assert {"moving_labels.nii.gz", "reference_labels.nii.gz", "moving_image.nii.gz", "reference_image.nii.gz",
            "true_displacement.nii.gz", "landmarks_moving.csv", "landmarks_reference.csv", "truth.json"} <= names
    truth = json.loads((phantom / "truth.json").read_text())
    assert truth["max_displacement_mm"] > 1.0
    m, _ = read_landmarks(str(phantom / "landmarks_moving.csv"))
    r, _ = read_landmarks(str(phantom / "landmarks_reference.csv"))
    # the true field maps the reference landmarks back onto the moving ones
    tf = sitk.DisplacementFieldTransform(sitk.ReadImage(str(phantom / "true_displacement.nii.gz"), sitk.sitkVectorFloat64))
    back = np.array([tf.TransformPoint(tuple(p)) for p in r])
    assert np.abs(back - m).max() < 0.2  # linear interpolation of the true field between voxels
    labels = sitk.GetArrayFromImage(sitk.ReadImage(str(phantom / "moving_labels.nii.gz")))
    assert set(np.unique(labels)) == {1, 2, 3, 4, 5}


def test_bad_image_inputs(phantom, tmp_path):
    b = base(phantom, tmp_path / "x")
    (tmp_path / "two.csv").write_text("x,y,z\n0,0,0\n1,1,1\n")
    r = run_taoreg(b + ["-taoreg_landmarks", str(phantom / "landmarks_moving.csv"),
                        "-taoreg_reference_landmarks", str(tmp_path / "two.csv")])
    assert r.returncode == 2 and "two.csv has 2 points, but -taoreg_landmarks has 3" in r.stderr
    r = run_taoreg(b + ["-taoreg_organs", "2,7"])
    assert r.returncode == 2 and "organ label 7 is missing" in r.stderr
    shifted = tmp_path / "far.nii.gz"
    img = sitk.ReadImage(str(phantom / "reference_labels.nii.gz"))
    img.SetOrigin((1000.0, 0.0, 0.0))
    sitk.WriteImage(img, str(shifted))
    args = list(b)
    args[args.index("-taoreg_reference_labels") + 1] = str(shifted)
    r = run_taoreg(args)
    assert r.returncode == 2 and "do not overlap" in r.stderr
    arr = sitk.GetArrayFromImage(sitk.ReadImage(str(phantom / "reference_labels.nii.gz")))
    arr[arr == 3] = 1  # the bladder is gone from the reference
    empty = sitk.GetImageFromArray(arr)
    empty.CopyInformation(img)
    empty.SetOrigin(sitk.ReadImage(str(phantom / "reference_labels.nii.gz")).GetOrigin())
    sitk.WriteImage(empty, str(tmp_path / "nobladder.nii.gz"))
    args[args.index("-taoreg_reference_labels") + 1] = str(tmp_path / "nobladder.nii.gz")
    r = run_taoreg(args)
    assert r.returncode == 2 and "organ label 3 is missing" in r.stderr and "nobladder" in r.stderr
    (tmp_path / "junk.nii.gz").write_bytes(b"\x1f\x8b not an image")
    args[args.index("-taoreg_reference_labels") + 1] = str(tmp_path / "junk.nii.gz")
    r = run_taoreg(args)
    assert r.returncode == 2 and "junk.nii.gz" in r.stderr and "Traceback" not in r.stderr
    r = run_taoreg(b + ["-taoreg_reference_image", str(phantom / "reference_image.nii.gz")])
    assert r.returncode == 2 and "-taoreg_reference_image" in r.stderr and "-taoreg_moving_image" in r.stderr
    r = run_taoreg(b + ["-taoreg_landmark_pairs", str(phantom / "landmarks_moving.csv")])
    assert r.returncode == 2 and "MOVING,REFERENCE" in r.stderr
    r = run_taoreg(b + ["-taoreg_landmark_pairs", f"{phantom / 'landmarks_moving.csv'},{tmp_path / 'two.csv'}"])
    assert r.returncode == 2 and "two.csv has 2" in r.stderr
    assert not (tmp_path / "x").exists() or not os.listdir(tmp_path / "x")


def test_identical_images_stop_at_once(phantom, tmp_path):
    # the moving labels as their own reference: within half a voxel everywhere, so there is
    # nothing to fit; no loads, E as given, no iteration
    out = tmp_path / "same"
    # and the landmarks as a 3D Slicer markups file in RAS, one far outside the mesh: not
    # moved, and said
    start, rows_in = read_landmarks(str(phantom / "landmarks_moving.csv"))
    points = [{"id": str(k), "label": r["name"], "position": [-p[0], -p[1], p[2]]}
              for k, (p, r) in enumerate(zip(start.tolist(), rows_in))]
    points.append({"id": "far", "label": "far", "position": [9999.0] * 3})
    doc = {"markups": [{"type": "Fiducial", "coordinateSystem": "RAS", "controlPoints": points}]}
    (tmp_path / "marks.mrk.json").write_text(json.dumps(doc))
    args = base(phantom, out) + ["-taoreg_report", "0", "-taoreg_landmarks", str(tmp_path / "marks.mrk.json"),
                                 "-taoreg_mesh_size", "5"]
    args[args.index("-taoreg_reference_labels") + 1] = str(phantom / "moving_labels.nii.gz")
    r = run_taoreg(args)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "WARNING: 1 landmark(s) lie outside the mesh and were not moved" in r.stderr
    s = json.loads((out / "summary.json").read_text())
    assert "nothing to register" in s["stop_reason"] and s["converged"] and s["iterations"] == 0
    assert s["E"]["2"] == 10.0 and s["inverted_elements"] == 0 and s["landmarks_outside_mesh"] == 1
    # nothing moved: the moved points are the input's, in LPS, in both files, with their fields
    moved, rows = read_landmarks(str(out / "landmarks.csv"))
    again, fields = read_landmarks(str(out / "landmarks.mrk.json"))
    np.testing.assert_allclose(moved, np.vstack([start, [[-9999.0, -9999.0, 9999.0]]]), atol=1e-9)
    np.testing.assert_array_equal(again, moved)
    assert [r["inside_mesh"] for r in rows] == ["1"] * len(start) + ["0"]
    assert [f["label"] for f in fields] == [r["name"] for r in rows_in] + ["far"]


def test_a_mask_whose_label_0_is_the_tissue(phantom, tmp_path):
    """A lung-style mask (1 the organ, 0 everything else): label 0 is taken as the tissue by
    default, meshed and kept at E0, and the organ is registered."""
    for which in ("moving", "reference"):
        img = sitk.ReadImage(str(phantom / f"{which}_labels.nii.gz"))
        mask = sitk.Cast(img == 2, sitk.sitkUInt8)
        sitk.WriteImage(mask, str(tmp_path / f"{which}_mask.nii.gz"))
    out = tmp_path / "mask"
    r = run_taoreg(["-taoreg_moving_labels", str(tmp_path / "moving_mask.nii.gz"), "-taoreg_reference_labels",
                    str(tmp_path / "reference_mask.nii.gz"), "-taoreg_fix_outer_boundary", "-taoreg_mesh_size", "4",
                    "-taoreg_alternate_cycles", "2", "-taoreg_report", "0", "-taoreg_output", str(out)])
    finished(r, out)
    s = json.loads((out / "summary.json").read_text())
    assert s["tissue_label"] == 0 and s["organ_labels"] == [1] and s["E"]["0"] == 10.0
    assert s["organs"]["1"]["dice_after"] > s["organs"]["1"]["dice_before"] + 0.05
    with h5py.File(out / "result.h5") as h5:
        assert set(np.unique(h5["cell_data/region"][:])) == {0, 1}


def test_organs_and_tissue_defaults():
    from taoreg.imaging.pipeline import organs_and_tissue
    from taoreg.inverse.settings import RegistrationSettings

    s = RegistrationSettings()
    a = np.array([0, 0, 0, 1, 1, 2, 3, 3, 3, 3, 3])
    assert organs_and_tissue(a, a, s, "m", "r") == ([1, 2], 3)  # the largest label but 0
    m = np.array([0, 0, 0, 1])
    assert organs_and_tissue(m, m, s, "m", "r") == ([1], 0)  # a mask: 0 is the tissue
    assert organs_and_tissue(a, a, s.replace(tissue_label=0), "m", "r") == ([1, 2, 3], 0)
    # the organs given: the same rule (0 is background beside a tissue label)
    c = np.array([0, 0, 0, 0, 1, 1, 2])
    assert organs_and_tissue(c, c, s, "m", "r") == ([2], 1)
    assert organs_and_tissue(c, c, s.replace(organs=(2,)), "m", "r") == ([2], 1)
    assert organs_and_tissue(m, m, s.replace(organs=(1,)), "m", "r") == ([1], 0)
    b = np.array([0, 0, 5, 5, 5, 5, 1])  # and bone, fixed, is no organ
    assert organs_and_tissue(b, b, s.replace(fixed_labels=(5,)), "m", "r") == ([1], 0)
