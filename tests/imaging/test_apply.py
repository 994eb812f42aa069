"""-taoreg_mode apply, the results' formats and fill value, and TransformParameters.txt, on a
tiny registration (one organ, 20 x 18 x 10 voxels, three optimizer iterations: ~3 s)."""
import csv
import json
import os
import re
import shutil

import numpy as np
import pytest
import SimpleITK as sitk

from taoreg.errors import InputError
from taoreg.imaging import apply as A
from taoreg.output import sha256
from tests.helpers.cli import run_taoreg
from tests.imaging.test_checks import UIDS, write_series

SPACING = (2.0, 2.0, 3.0)


def _labels(centre, radii):
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in (20, 18, 10)], indexing="ij"), -1).astype(float)
    lab = np.ones(idx.shape[:3], np.uint8)
    lab[(((idx - centre) * SPACING / radii) ** 2).sum(-1) <= 1] = 2
    img = sitk.GetImageFromArray(np.ascontiguousarray(lab.transpose(2, 1, 0)))
    img.SetSpacing(SPACING)
    img.SetOrigin((-10.0, 5.0, 2.0))
    return img, idx


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    """The inputs and the result folder of a tiny registration, its images written as .mha; the
    moving image covers part of the labels only (x < 14 voxels), so warped_image has fill voxels."""
    root = tmp_path_factory.mktemp("apply")
    moving, idx = _labels(np.array([9.5, 8.5, 4.5]), np.array([9.0, 8.0, 8.0]))
    reference, _ = _labels(np.array([10.0, 8.5, 4.5]), np.array([10.0, 7.5, 8.0]))
    sitk.WriteImage(moving, str(root / "moving_labels.nii.gz"))
    sitk.WriteImage(reference, str(root / "reference_labels.nii.gz"))
    values = (100 * np.sin(idx[..., 0] / 3) + 50 * idx[..., 1] - 300).astype(np.int16)
    image = sitk.GetImageFromArray(np.ascontiguousarray(values.transpose(2, 1, 0)))
    image.CopyInformation(moving)
    sitk.WriteImage(image[:14], str(root / "moving_image.nii.gz"))
    (root / "points.csv").write_text("x,y,z,name\n9,22,15,a\n14,20,14,b\n30,30,20,c\n")
    out = root / "reg"
    r = run_taoreg(["-taoreg_moving_labels", str(root / "moving_labels.nii.gz"), "-taoreg_reference_labels",
                    str(root / "reference_labels.nii.gz"), "-taoreg_fix_outer_boundary", "-taoreg_moving_image",
                    str(root / "moving_image.nii.gz"), "-taoreg_landmarks", str(root / "points.csv"),
                    "-taoreg_mesh_size", "6", "-taoreg_alternate_cycles", "1", "-tao_max_it", "2",
                    "-taoreg_contour_uncertainty", "0", "-taoreg_load_selection", "0", "-taoreg_report", "0",
                    "-taoreg_image_format", "mha", "-taoreg_output", str(out)])
    assert r.returncode == 0, r.stderr[-3000:]
    return root, out


def _array(path):
    return sitk.GetArrayFromImage(sitk.ReadImage(str(path)))


def _same_image(a, b):
    a, b = sitk.ReadImage(str(a)), sitk.ReadImage(str(b))
    assert (a.GetSize(), a.GetOrigin(), a.GetSpacing(), a.GetDirection(), a.GetPixelID()) == \
        (b.GetSize(), b.GetOrigin(), b.GetSpacing(), b.GetDirection(), b.GetPixelID())
    assert np.array_equal(sitk.GetArrayFromImage(a), sitk.GetArrayFromImage(b))


def _points(path):
    with open(path) as fh:
        rows = list(csv.DictReader(fh))
    return np.array([[float(r[c]) for c in "xyz"] for r in rows]), rows


def test_result_images_in_the_format_asked_for_filled_with_the_moving_minimum(case):
    root, out = case
    names = os.listdir(out)
    assert {"displacement.mha", "warped_labels.mha", "warped_image.mha", "jacobian.mha",
            "TransformParameters.txt"} <= set(names)
    assert not [n for n in names if n.endswith(".nii.gz")]
    warped, lowest = _array(out / "warped_image.mha"), float(_array(root / "moving_image.nii.gz").min())
    assert lowest == -392.0 and warped.min() == lowest  # not -1000: the moving image's own background
    assert (warped == lowest).mean() > 0.2  # the voxels the map takes beyond the (cropped) moving image
    s = (out / "summary.json").read_text()
    assert '"warped_image_default_value": -392.0' in s
    # what the notes and the summary name follows the format (they said displacement.nii.gz, field_mask.nii.gz)
    assert "of displacement.mha " in sitk.ReadImage(str(out / "jacobian.mha")).GetMetaData("ITK_FileNotes")
    assert "(field_mask.mha: 1 where" in json.loads(s)["map"]["outside_mesh"]


def test_apply_on_two_ranks_gives_the_registrations_own_outputs_again(case, tmp_path):
    root, out = case
    r = run_taoreg(["-taoreg_mode", "apply", "-taoreg_transform", str(out), "-taoreg_output", str(tmp_path),
                    "-taoreg_apply_labels", str(root / "moving_labels.nii.gz"), "-taoreg_warped_labels",
                    "warped_labels.mha", "-taoreg_apply_image", str(root / "moving_image.nii.gz"),
                    "-taoreg_warped_image", "warped_image.mha", "-taoreg_apply_landmarks", str(root / "points.csv")],
                   ranks=2)
    assert r.returncode == 0, r.stderr[-3000:]
    assert sorted(os.listdir(tmp_path)) == ["apply.json", "landmarks.csv", "warped_image.mha",
                                            "warped_labels.mha"]  # no lock left
    record = json.loads((tmp_path / "apply.json").read_text())  # what was run, as the other modes record it
    p = record["provenance"]
    assert p["ranks"] == 2 and {"taoreg", "PETSc", "numpy"} <= set(p["versions"]) and "apply" in p["command_line"]
    assert p["options"]["-taoreg_transform"] == {"value": str(out), "source": "command line"}
    assert p["options"]["-taoreg_interpolator"] == {"value": "linear", "source": "default"}
    assert p["inputs"]["transform"] == {"path": str(out / "displacement.mha"), "sha256": sha256(out / "displacement.mha")}
    assert p["inputs"]["label map"]["sha256"] == sha256(root / "moving_labels.nii.gz") and "options_file" not in p
    assert record["files"] == {n: sha256(tmp_path / n) for n in ("landmarks.csv", "warped_image.mha",
                                                                  "warped_labels.mha")}
    assert record["outputs"]["warped_image.mha"]["interpolator"] == "linear"
    assert record["outputs"]["warped_image.mha"]["default_value"] == -392.0
    assert record["outputs"]["warped_labels.mha"]["interpolator"] == "nearest"
    _same_image(tmp_path / "warped_labels.mha", out / "warped_labels.mha")
    _same_image(tmp_path / "warped_image.mha", out / "warped_image.mha")
    moved, rows = _points(tmp_path / "landmarks.csv")
    want, want_rows = _points(out / "landmarks.csv")
    assert np.abs(moved - want).max() < 1e-6 and np.abs(want[:2] - _points(root / "points.csv")[0][:2]).max() > 0.5
    assert [r["inside_mesh"] for r in rows] == [r["inside_mesh"] for r in want_rows] == ["1", "1", "0"]


def test_apply_with_bspline_a_default_value_and_other_formats(case, tmp_path):
    root, out = case
    rmap = A.read_map(str(out / "transform.h5"))
    got, fill = A.warp_image(rmap, str(root / "moving_image.nii.gz"), "bspline", 7)
    assert fill == 7.0
    field = sitk.ReadImage(str(out / "displacement.mha"))
    moving = sitk.ReadImage(str(root / "moving_image.nii.gz"))
    want = sitk.Resample(moving, field, sitk.DisplacementFieldTransform(sitk.Image(field)), sitk.sitkBSpline, 7.0,
                         sitk.sitkFloat32)
    assert got.GetOrigin() == field.GetOrigin() and got.GetSize() == field.GetSize()
    assert np.array_equal(sitk.GetArrayFromImage(got), sitk.GetArrayFromImage(want))
    assert (sitk.GetArrayFromImage(got) == 7).mean() > 0.2
    moved = A.move_points(A.read_map(str(out)), str(root / "points.csv"))
    names = A.write_applied(str(tmp_path), [("image.nrrd", got, "image", "bspline")], [("moved.fcsv", *moved)])
    assert names == ["image.nrrd", "moved.fcsv"]
    assert np.array_equal(_array(tmp_path / "image.nrrd"), sitk.GetArrayFromImage(want))
    # points need the FE map: a field file alone maps reference points, and is refused
    with pytest.raises(InputError, match="give the result folder"):
        A.move_points(rmap, str(root / "points.csv"))


def test_the_apply_modes_refusals(case, tmp_path):
    root, out = case
    with pytest.raises(InputError, match="extension chooses the format"):
        A.check_name("warped.png", "image", "warped_image")
    with pytest.raises(InputError, match="must be a file name"):
        A.check_name("../x.nii.gz", "image", "warped_image")
    with pytest.raises(InputError, match="not a result folder"):
        A.read_map(str(tmp_path))
    with pytest.raises(InputError, match="a displacement field has 3"):
        A.read_map(str(root / "moving_labels.nii.gz"))
    for inverse in ("inverse_displacement.mha", "inverse_transform.h5"):  # it maps moving -> reference
        with pytest.raises(InputError, match="inverse field u"):
            A.read_map(str(out / inverse))


def test_apply_into_the_result_folder_a_dicom_image_ras_points_and_labels_always_nearest(case, tmp_path):
    """In the registration's own folder (its summary.json, taoreg.log, options_used.opts kept):
    a DICOM folder of two series (-taoreg_dicom_series was refused as unused), a RAS CSV
    (-taoreg_csv_coordinates was refused; the points were read and written LPS), and a label
    map resampled nearest with 0 outside whatever the image's interpolator and default value
    (bspline gave non-integer labels, -1000 filled the label map)."""
    root, out = case
    reg = shutil.copytree(out, tmp_path / "reg")
    kept = {n: (reg / n).read_bytes() for n in ("summary.json", "taoreg.log", "options_used.opts")}
    values = _array(root / "moving_image.nii.gz")
    dicom = write_series(tmp_path / "dcm", values, UIDS[0], origin=(-10.0, 5.0, 2.0))
    write_series(tmp_path / "dcm", values + 7, UIDS[1], origin=(-10.0, 5.0, 2.0))
    ras = np.array([[-9, -22, 15], [-14, -20, 14], [-30, -30, 20]])  # points.csv's, x and y negated
    (tmp_path / "ras.csv").write_text("x,y,z,name\n" + "".join(f"{x},{y},{z},{n}\n" for (x, y, z), n in
                                                              zip(ras, "abc")))
    r = run_taoreg(["-taoreg_mode", "apply", "-taoreg_transform", str(reg), "-taoreg_output", str(reg),
                    "-taoreg_apply_labels", str(root / "moving_labels.nii.gz"), "-taoreg_warped_labels", "ctv.mha",
                    "-taoreg_apply_image", dicom, "-taoreg_dicom_series", UIDS[1], "-taoreg_warped_image", "ct.nrrd",
                    "-taoreg_interpolator", "bspline", "-taoreg_default_value", "-1000", "-taoreg_apply_landmarks",
                    str(tmp_path / "ras.csv"), "-taoreg_csv_coordinates", "RAS", "-taoreg_moved_landmarks", "ras.csv"])
    assert r.returncode == 0, r.stderr[-3000:]
    assert {n: (reg / n).read_bytes() for n in kept} == kept
    _same_image(reg / "ctv.mha", out / "warped_labels.mha")
    want, fill = A.warp_image(A.read_map(str(out)), dicom, "bspline", -1000, series=(UIDS[1],))
    assert fill == -1000.0 and np.array_equal(_array(reg / "ct.nrrd"), sitk.GetArrayFromImage(want))
    moved, _ = _points(reg / "ras.csv")
    assert np.abs(moved * [-1, -1, 1] - _points(out / "landmarks.csv")[0]).max() < 1e-6
    record = json.loads((reg / "apply.json").read_text())
    assert record["outputs"]["ras.csv"]["csv_coordinates"] == "RAS"
    assert record["outputs"]["ctv.mha"] == {"from": str(root / "moving_labels.nii.gz"), "kind": "label map",
                                            "interpolator": "nearest", "default_value": 0.0}


def test_the_field_read_is_the_one_summary_json_lists_and_a_registrations_files_stay(case, tmp_path):
    """A result folder written again in another image format keeps the older displacement.*:
    read_map took displacement.nii.gz first; it takes the one summary.json lists, and refuses
    to guess without it.  An apply into a result folder never replaces the registration's
    files; an earlier apply's may be."""
    from taoreg.app.apply import refuse_replacing

    root, out = case
    reg = shutil.copytree(out, tmp_path / "reg")
    stale = sitk.Image(sitk.ReadImage(str(out / "displacement.mha")))
    stale = sitk.Compose(*[sitk.Image(stale.GetSize(), sitk.sitkFloat64)] * 3)
    stale.CopyInformation(sitk.ReadImage(str(out / "displacement.mha")))
    sitk.WriteImage(stale, str(reg / "displacement.nii.gz"))
    field = sitk.GetArrayFromImage(A.read_map(str(reg)).field)
    assert np.array_equal(field, _array(out / "displacement.mha")) and np.abs(field).max() > 0.1
    for name in ("summary.json", "taoreg.log", "options_used.opts", "warped_labels.mha"):
        with pytest.raises(InputError, match=f"{name} there is the registration's"):
            refuse_replacing(str(reg), str(tmp_path / "reg"), ["ctv.mha", name])
    (reg / "ctv.mha").write_text("an earlier apply's")
    refuse_replacing(str(out), str(reg), ["ctv.mha", "apply.json"])
    os.remove(reg / "summary.json")
    with pytest.raises(InputError, match="holds displacement.nii.gz and displacement.mha, and no summary.json"):
        A.read_map(str(reg))
    with pytest.raises(InputError, match="ctv.mha there is the registration's"):  # no list: nothing there replaced
        refuse_replacing(str(reg), str(reg), ["ctv.mha"])


def test_a_default_value_without_a_moving_image_is_refused_as_unused(case, tmp_path):
    """A registration without a moving image read -taoreg_default_value and did nothing with it."""
    from petsc4py import PETSc

    from taoreg.app.modes import run_image_registration
    from taoreg.app.options import AppOptions
    from taoreg.app.table import OPTIONS, PREFIX

    root, _ = case
    db = PETSc.Options()
    given = {"moving_labels": root / "moving_labels.nii.gz", "reference_labels": tmp_path / "none.nii.gz",
             "default_value": "-1000", "output": tmp_path / "out"}
    for name, value in given.items():
        db.setValue(PREFIX + name, str(value))
    try:
        with pytest.raises(InputError, match="^option -taoreg_default_value was given but is not used by this run"):
            run_image_registration(PETSc.COMM_WORLD.tompi4py(), AppOptions(OPTIONS, PREFIX, db))
    finally:
        for name in given:
            db.delValue(PREFIX + name)


def transformix_parameters(path):
    """An elastix parameter file as transformix reads it: (Name value ...) lines, // comments."""
    params = {}
    for line in open(path):
        line = line.split("//", 1)[0].strip()
        m = re.fullmatch(r"\((\w+)\s+(.*)\)", line)
        if m:
            params[m.group(1)] = [v.strip('"') for v in re.findall(r'"[^"]*"|\S+', m.group(2))]
    return params


def test_transformix_reads_the_parameter_file_as_warped_labels(case):
    root, out = case
    p = transformix_parameters(out / "TransformParameters.txt")
    assert p["Transform"] == ["DeformationFieldTransform"] and p["DeformationFieldInterpolationOrder"] == ["1"]
    field_path = os.path.join(out, p["DeformationFieldFileName"][0])  # relative: beside the parameter file
    field = sitk.Cast(sitk.ReadImage(field_path), sitk.sitkVectorFloat64)
    grid = sitk.Image([int(v) for v in p["Size"]], sitk.sitkUInt8)
    grid.SetSpacing([float(v) for v in p["Spacing"]])
    grid.SetOrigin([float(v) for v in p["Origin"]])
    grid.SetDirection(np.array([float(v) for v in p["Direction"]]).reshape(3, 3).T.ravel().tolist())  # by columns
    interpolator = {"FinalNearestNeighborInterpolator": sitk.sitkNearestNeighbor}[p["ResampleInterpolator"][0]]
    moving = sitk.ReadImage(str(root / "moving_labels.nii.gz"))
    warped = sitk.Resample(moving, grid, sitk.DisplacementFieldTransform(field), interpolator,
                           float(p["DefaultPixelValue"][0]))
    assert np.array_equal(sitk.GetArrayFromImage(warped), _array(out / "warped_labels.mha"))


def test_the_parameter_files_direction_is_written_column_by_column_as_elastix_does(tmp_path):
    from taoreg.imaging.transformix import parameter_text

    field = sitk.Image([3, 4, 5], sitk.sitkVectorFloat64, 3)
    c, s = np.cos(0.3), np.sin(0.3)
    rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    field.SetDirection(rotation.ravel().tolist())
    (tmp_path / "TransformParameters.txt").write_text(parameter_text(field, "displacement.nrrd"))
    p = transformix_parameters(tmp_path / "TransformParameters.txt")
    assert np.allclose(np.array([float(v) for v in p["Direction"]]).reshape(3, 3).T, rotation, atol=1e-15)
    assert p["Size"] == ["3", "4", "5"] and p["ResultImageFormat"] == ["nrrd"]
