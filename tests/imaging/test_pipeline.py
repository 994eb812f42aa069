"""From label images to results, end to end on a small phantom (serial command line)."""
import json
import os

import h5py
import meshio
import numpy as np
import pytest
import SimpleITK as sitk
from scipy.spatial import cKDTree

from taoreg.imaging.landmarks import read_landmarks
from taoreg.mesh.io import read_mesh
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


def test_end_to_end_on_a_small_phantom(phantom, tmp_path):
    out = tmp_path / "reg"
    args = base(phantom, out) + ["-taoreg_moving_image", str(phantom / "moving_image.nii.gz"),
                                 "-taoreg_landmarks", str(phantom / "landmarks_moving.csv"),
                                 "-taoreg_reference_landmarks", str(phantom / "landmarks_reference.csv"),
                                 "-taoreg_mesh_size", "3.5", "-taoreg_alternate_cycles", "3", "-taoreg_vtu"]
    r = run_taoreg(args)
    assert r.returncode == 0, r.stderr[-3000:]
    for name in ("displacement.nii.gz", "transform.h5", "jacobian.nii.gz", "warped_labels.nii.gz", "result.vtu",
                 "inverse_displacement.nii.gz", "inverse_transform.h5", "field_mask.nii.gz", "inverse_field_mask.nii.gz",
                 "taoreg.log",
                 "warped_image.nii.gz", "landmarks.csv", "result.h5", "result.xdmf", "moving_mesh.xdmf",
                 "moving_mesh.h5", "report.png", "summary.json"):
        assert (out / name).exists(), name
    # each file says what it holds: the NIfTI description, HDF5 attributes, XDMF region names
    descrip = {n: sitk.ReadImage(str(out / n)).GetMetaData("descrip") for n in
               ("displacement.nii.gz", "inverse_displacement.nii.gz", "jacobian.nii.gz", "field_mask.nii.gz")}
    assert "reference point y -> moving point y + D(y)" in descrip["displacement.nii.gz"]
    assert "moving point x -> reference point x + u(x)" in descrip["inverse_displacement.nii.gz"]
    assert "det(I + grad D)" in descrip["jacobian.nii.gz"] and "extended" in descrip["field_mask.nii.gz"]
    with h5py.File(out / "result.h5") as h5:
        assert "moving -> reference" in h5["point_data/displacement"].attrs["about"]
        assert "mm" in h5.attrs["units"] and "kPa" in h5["cell_data/E"].attrs["about"]
        U = h5["point_data/displacement"][:]
    xdmf = meshio.read(str(out / "result.xdmf"))
    assert {n: int(v[0]) for n, v in xdmf.field_data.items()} == {"tissue": 1, "prostate": 2, "bladder": 3,
                                                                  "rectum": 4, "bone": 5}
    vtu = meshio.read(str(out / "result.vtu"))
    assert np.array_equal(vtu.point_data["displacement"], U) and np.array_equal(vtu.points, xdmf.points)
    # the organ surfaces: the registered one is the moving one moved by u, and lies on the reference
    for organ, name in ((2, "prostate"), (3, "bladder"), (4, "rectum")):
        before, after, target = (meshio.read(str(out / f"surface_{organ}_{name}_{stage}.stl"))
                                 for stage in ("moving", "registered", "reference"))
        dist, index = cKDTree(xdmf.points).query(before.points)  # STL is float32: the nearest node
        assert dist.max() < 1e-4
        np.testing.assert_allclose(after.points, before.points + U[index], atol=1e-4)  # STL is float32
        gap = np.linalg.norm(after.points[:, None, :] - target.points[None, ::7, :], axis=2).min(axis=1)
        assert np.median(gap) < 1.5, organ  # the reference vertices are ~1 mm apart: a sample of them
    # taoreg.log: the console of the run, up to the writing of its results
    log = (out / "taoreg.log").read_text().splitlines()
    said = [l for l in r.stdout.splitlines() if not l.startswith("taoreg: wrote")]
    assert said == [l for l in log if l in said] and len(said) > 10 and any(" Phi " in l for l in log)
    # the transform file is the field: SimpleITK reads it as a transform and maps points alike
    field_tx = sitk.DisplacementFieldTransform(sitk.Cast(sitk.ReadImage(str(out / "displacement.nii.gz")),
                                                         sitk.sitkVectorFloat64))
    tx = sitk.ReadTransform(str(out / "transform.h5"))
    ref_img = sitk.ReadImage(str(phantom / "reference_labels.nii.gz"))
    for index in ((20, 20, 8), (30, 25, 10), (10, 35, 5)):
        y = ref_img.TransformIndexToPhysicalPoint(index)
        assert np.allclose(tx.TransformPoint(y), field_tx.TransformPoint(y), atol=1e-9)
    # SimpleITK's Resample through the transform file gives warped_labels.nii.gz
    moving_img = sitk.ReadImage(str(phantom / "moving_labels.nii.gz"))
    again = sitk.Resample(moving_img, ref_img, tx, sitk.sitkNearestNeighbor, 0)
    warped = sitk.GetArrayFromImage(sitk.ReadImage(str(out / "warped_labels.nii.gz")))
    assert np.mean(sitk.GetArrayFromImage(again) != warped) < 1e-3  # ties at voxel faces aside
    jac = sitk.ReadImage(str(out / "jacobian.nii.gz"))
    assert jac.GetSize() == ref_img.GetSize() and 0.2 < np.median(sitk.GetArrayViewFromImage(jac)) < 5
    s = json.loads((out / "summary.json").read_text())
    for organ, m in s["organs"].items():
        assert m["dice_after"] > m["dice_before"], organ
        assert m["surface_rms_mm_after"] < 1.0, (organ, m)  # below one voxel (1 mm in-plane)
    # landmarks inside the prostate: better than the identity ("rigid": bones aligned)
    moved, _ = read_landmarks(str(out / "landmarks.csv"))
    truth, _ = read_landmarks(str(phantom / "landmarks_reference.csv"))
    start, _ = read_landmarks(str(phantom / "landmarks_moving.csv"))
    assert np.linalg.norm(moved - truth, axis=1).mean() < np.linalg.norm(start - truth, axis=1).mean()
    # landmarks.csv: the input's columns, the moving point and the displacement beside the moved one
    _, rows = read_landmarks(str(out / "landmarks.csv"))
    _, rows_in = read_landmarks(str(phantom / "landmarks_moving.csv"))
    assert [r["name"] for r in rows] == [r["name"] for r in rows_in]
    moving = np.array([[float(r[f"moving_{c}"]) for c in "xyz"] for r in rows])
    shift = np.array([[float(r[f"d{c}"]) for c in "xyz"] for r in rows])
    assert np.array_equal(moving, start) and np.allclose(moving + shift, moved, atol=1e-9)
    assert all(r["inside_mesh"] == "1" for r in rows)
    # the error at the reference landmarks: per landmark, and in the summary and the console
    error = np.array([float(r["error_mm"]) for r in rows])
    np.testing.assert_allclose(error, np.linalg.norm(moved - truth, axis=1), atol=1e-9)
    e = s["landmark_error_mm"]
    assert e["count"] == len(truth) and e["after"]["mean"] == pytest.approx(error.mean())
    assert e["after"]["mean"] < e["before"]["mean"] and "taoreg: landmark error (" in r.stdout
    # the inverse field is the FE map on the moving grid: SimpleITK carries the moving points
    # as the mesh did (to its linear interpolation between voxels), and the field brings them back
    inverse = sitk.ReadTransform(str(out / "inverse_transform.h5"))
    carried = np.array([inverse.TransformPoint(tuple(p)) for p in start])
    assert np.abs(carried - moved).max() < 0.2
    back = np.array([tx.TransformPoint(tuple(p)) for p in moved])
    assert np.abs(back - start).max() < 0.2
    mask = sitk.GetArrayFromImage(sitk.ReadImage(str(out / "field_mask.nii.gz")))
    # the displacement field is an ITK transform on the reference grid
    field = sitk.ReadImage(str(out / "displacement.nii.gz"))
    ref = sitk.ReadImage(str(phantom / "reference_labels.nii.gz"))
    assert field.GetPixelID() == sitk.sitkVectorFloat64 and field.GetSize() == ref.GetSize()
    sitk.DisplacementFieldTransform(sitk.Cast(field, sitk.sitkVectorFloat64))
    assert s["map"]["reference_voxels_inside_mesh"] == pytest.approx(mask.mean())
    assert s["map"]["outside_mesh"].startswith("extended")
    assert "min_jacobian" in s["map"] and s["mesh_quality"]["inverted"] == 0
    # the mesh can be reused, and gives the same registration: it reads back as the mesh that
    # was registered, and a run on it follows the same path (its first iterations here)
    saved = read_mesh(str(out / "moving_mesh.xdmf"))
    with h5py.File(out / "result.h5") as h5:
        assert np.array_equal(saved.points, h5["mesh/points"][:]) and np.array_equal(saved.tets, h5["mesh/tetrahedra"][:])
        assert np.array_equal(saved.regions, h5["cell_data/region"][:])
        # the first Galerkin round's first cycle (taoreg.inverse.rounds)
        first = h5["history/objective"][:][(h5["history/cycle"][:] == 1) & (h5["history/round"][:] == 1)]
    again = tmp_path / "again"
    # and a label name that matplotlib would read as mathtext is drawn as it is
    args2 = base(phantom, again) + ["-taoreg_moving_mesh", str(out / "moving_mesh.xdmf"), "-taoreg_alternate_cycles", "1",
                                    "-tao_max_it", "2"]
    args2[args2.index("-taoreg_label_names") + 1] = "1:tissue,2:$\\bad{$,3:bladder,4:rectum,5:bone"
    r2 = run_taoreg(args2)
    assert r2.returncode == 0, r2.stderr[-2000:]
    assert "WARNING" not in r2.stderr and "Traceback" not in r2.stderr
    assert (again / "report.png").exists() and (again / "displacement.nii.gz").exists()
    s2 = json.loads((again / "summary.json").read_text())
    assert s2["report"] == "report.png"
    assert s2["surface_rms_before_mm"] == s["surface_rms_before_mm"]
    with h5py.File(again / "result.h5") as h5:
        path = h5["history/objective"][:][h5["history/round"][:] == 1]
    assert len(path) >= 2 and len(first) >= len(path)
    np.testing.assert_allclose(path, first[:len(path)], rtol=1e-6)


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
