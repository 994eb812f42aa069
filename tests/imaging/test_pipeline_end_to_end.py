"""From label images to every result file, end to end on the small phantom (serial command
line): what each file holds, in the users' tools' conventions, and a run on the saved mesh."""
import json

import h5py
import meshio
import numpy as np
import pytest
import SimpleITK as sitk
from scipy.spatial import cKDTree

from taoreg.imaging.landmarks import read_landmarks
from taoreg.mesh.io import read_mesh
from tests.helpers.cli import run_taoreg
from tests.helpers.phantoms import base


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
