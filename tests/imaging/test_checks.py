"""Roles and inputs that cannot be silently wrong (issue 32): an automatic tissue where label 0
is the body, loads named on the tissue or a fixed label, a moving image that does not cover
the moving labels, single slices, and DICOM series folders; all on small arrays, no meshing."""
import locale
import os

import numpy as np
import pytest
import SimpleITK as sitk

from taoreg.errors import InputError
from taoreg.imaging import checks
from taoreg.imaging.io import image_input, read_image, read_labels
from taoreg.imaging.inputs import RegistrationInputs
from taoreg.imaging.pipeline import organs_and_tissue, read_inputs
from taoreg.inverse.roles import label_roles
from taoreg.inverse.settings import RegistrationSettings
from taoreg.mesh.labels import MeshingSettings

NAMES = {2: "prostate", 3: "bladder", 4: "rectum"}


def pelvis(body, air=0):
    """[z, y, x] labels: a bladder (3), a prostate (2) and a larger rectum (4) in `body`,
    with `air` voxels of label 0 around the body along x and y."""
    a = np.full((12, 20, 20), body, np.int32)
    a[3:9, 4:9, 5:15] = 3
    a[3:9, 9:12, 7:13] = 2
    a[2:10, 12:19, 3:17] = 4
    return np.pad(a, ((0, 0), (air, air), (air, air)))


def test_an_automatic_tissue_is_refused_where_label_0_is_the_body():
    """0 body, 2 prostate, 3 bladder, 4 rectum: the rule took the rectum (the largest label
    but 0) as the tissue without a word.  Refused, saying -taoreg_tissue_label 0; label 0 as
    air around a body label, or as the tissue when named, passes."""
    s = RegistrationSettings(label_names=NAMES)
    a = pelvis(0)
    for settings in (s, s.replace(organs=(2, 3))):
        with pytest.raises(InputError) as e:
            organs_and_tissue(a, a, settings, "m.nii.gz", "r.nii.gz", (1.0, 1.0, 2.0))
        assert e.value.marked == ("m.nii.gz: the automatic tissue would be label 4 (rectum), but label 0 is larger "
                                  "(3608 voxels against 784) and surrounds the organs (87% of their outer faces "
                                  "against 13%): if label 0 is the body, set `tissue_label` 0 (or `tissue_label` 4 "
                                  "to keep label 4 (rectum) as the tissue)")
    assert organs_and_tissue(a, a, s.replace(tissue_label=0), "m", "r", (1.0, 1.0, 2.0)) == ([2, 3, 4], 0)
    b = pelvis(1, air=10)  # label 0 the larger, but the organs are in the body
    assert (b == 0).sum() > (b == 1).sum()
    assert organs_and_tissue(b, b, s, "m", "r", (1.0, 1.0, 2.0)) == ([2, 3, 4], 1)
    assert checks.bordering(np.array([0, 2, 2, 1, 1]), None, [2]) == {0: 1.0, 1: 1.0}


def test_force_labels_naming_the_tissue_or_a_fixed_label_are_refused():
    sizes = {1: 100.0, 2: 10.0, 3: 10.0, 5: 5.0}
    for force, says in (((2, 5), "`force_labels` names 5, a fixed label (`fixed_labels`): its nodes do not move"),
                        ((1, 2), "`force_labels` names 1 (tissue), the tissue (`tissue_label`), whose E0 fixes")):
        with pytest.raises(InputError) as e:
            label_roles(sizes, [2, 3], (5,), force_labels=force, names={1: "tissue"})
        assert e.value.marked.startswith(says)
    assert label_roles(sizes, [2, 3], (5,), force_labels=(3,)).force == (3,)
    assert label_roles(sizes, [2, 3], (5,)).force == (2, 3)  # by default, the organs
    labels = sitk.GetImageFromArray(pelvis(1))  # from label images, before the meshing
    with pytest.raises(InputError, match="^force_labels names 1, the tissue"):
        read_inputs(RegistrationInputs(labels, labels), RegistrationSettings().replace(force_labels=(1, 2)),
                    MeshingSettings())


def image(size=(30, 30, 15), origin=(0.0, 0.0, 0.0), value=1.0):
    out = sitk.Image(size, sitk.sitkFloat32) + value
    out.SetSpacing((1.0, 1.0, 2.0))
    out.SetOrigin(origin)
    return out


def test_a_moving_image_must_cover_the_moving_labels():
    """Measured (checks.check_moving_image): the warped image is fill where the moving image
    does not reach; below half the labels' extent, refused; less than all, warned of."""
    labels = image()
    assert checks.check_moving_image(image(), labels, "moving image i.nii", "moving labels l.nii") is None
    assert checks.check_moving_image(image((40, 40, 20), (-5.0, -5.0, -4.0)), labels, "i", "l") is None
    warned = checks.check_moving_image(image(origin=(7.5, 0.0, 0.0)), labels, "moving image i.nii",
                                       "moving labels l.nii")
    assert warned == ("moving image i.nii covers 77% of moving labels l.nii (image x 7.5..36.5, y 0..29, z 0..28 mm; "
                      "labels x 0..29, y 0..29, z 0..28 mm): about 23% of warped_image will be fill, and an image "
                      "term sees only the rest")
    for shift in (20.0, 100.0):
        with pytest.raises(InputError, match=r"^moving image i.nii covers (33|0)% of moving labels l.nii \(image x "
                                             r".*\): the warped image would be mostly fill"):
            checks.check_moving_image(image(origin=(shift, 0.0, 0.0)), labels, "moving image i.nii",
                                      "moving labels l.nii")


def test_single_slices_and_2d_images_are_refused(tmp_path):
    """A single DICOM slice (97 x 107 x 1) was taken as the moving image: its warped image was
    98.6% fill, without a word."""
    with pytest.raises(InputError, match=r"^moving image is a single slice \(5 x 6 x 1 voxels, one along z\): a 3-D "
                                         r"registration needs a volume of at least 2 voxels along every axis$"):
        image_input(image((5, 6, 1)), "moving image")
    sitk.WriteImage(sitk.Image((4, 1, 3), sitk.sitkUInt8), str(tmp_path / "thin.nii.gz"))
    with pytest.raises(InputError, match=f"^reference labels image {tmp_path / 'thin.nii.gz'} is a single slice "
                                         r"\(4 x 1 x 3 voxels, one along y\)"):
        read_labels(str(tmp_path / "thin.nii.gz"), "reference labels")


def write_series(folder, array, uid, origin=(0.0, 0.0, 0.0)):
    """A DICOM series as SimpleITK writes one: a file per slice, with the tags a reader needs.

    GDCM's writer leaves the process's LC_CTYPE at "C" (seen with these tags): Python's
    open() then decodes ASCII, and every later test of the worker that reads a UTF-8 file
    failed.  The locale is put back."""
    saved = locale.setlocale(locale.LC_ALL)
    try:
        return _write_series(folder, array, uid, origin)
    finally:
        locale.setlocale(locale.LC_ALL, saved)


def _write_series(folder, array, uid, origin):
    os.makedirs(folder, exist_ok=True)
    volume = sitk.GetImageFromArray(array.astype(np.int16))
    volume.SetSpacing((1.0, 1.0, 2.0))
    volume.SetOrigin(origin)
    writer = sitk.ImageFileWriter()
    writer.KeepOriginalImageUIDOn()
    for k in range(volume.GetDepth()):
        s = volume[:, :, k]
        for tag, value in (("0020|000e", uid), ("0020|000d", "1.2.826.0.1.3680043.2.1125.1"), ("0008|0060", "CT"),
                           ("0020|0013", str(k)), ("0020|0037", "1\\0\\0\\0\\1\\0"), ("0018|0050", "2"),
                           ("0020|0032", "\\".join(map(str, volume.TransformIndexToPhysicalPoint((0, 0, k)))))):
            s.SetMetaData(tag, value)
        writer.SetFileName(os.path.join(folder, f"{uid[-3:]}_{k:03d}.dcm"))
        writer.Execute(s)
    return str(folder)


UIDS = ("1.2.826.0.1.3680043.2.1125.2.101", "1.2.826.0.1.3680043.2.1125.2.102")


def test_dicom_series_folders_are_read(tmp_path):
    """A series folder was refused as "moving image image .../dcm does not exist"; it is read,
    the series chosen by UID when there are several; a folder of no series says so."""
    a = np.arange(5 * 6 * 7).reshape(5, 6, 7)
    one = write_series(tmp_path / "one", a, UIDS[0])
    got = read_image(one, "moving image")
    assert got.GetSize() == (7, 6, 5) and got.GetSpacing() == (1.0, 1.0, 2.0)
    assert np.array_equal(sitk.GetArrayFromImage(got), a)
    two = write_series(tmp_path / "one", a + 1, UIDS[1], origin=(1.0, 2.0, 3.0))
    with pytest.raises(InputError) as e:
        read_image(two, "moving image")
    assert e.value.marked == (f"moving image {two} holds 2 DICOM series and `dicom_series` names none of them: "
                              f"choose one by its UID ({UIDS[0]}, {UIDS[1]})")
    got = read_image(two, "moving image", series=("9.9", UIDS[1]))
    assert got.GetOrigin() == (1.0, 2.0, 3.0) and np.array_equal(sitk.GetArrayFromImage(got), a + 1)
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "a.txt").write_text("no image")
    with pytest.raises(InputError, match=f"^moving image {tmp_path / 'notes'} is a folder but not a DICOM series"):
        read_image(str(tmp_path / "notes"), "moving image")
    with pytest.raises(InputError, match=r"is a single slice \(7 x 6 x 1 voxels, one along z\): .*every axis; a "
                                         r"DICOM file is one slice: give the folder of its series$"):
        read_image(sorted(str(p) for p in (tmp_path / "one").iterdir())[0], "moving image")


def test_a_partial_cover_is_a_warning_of_the_run():
    """read_inputs keeps the warning for the console (register_images prints it as a WARNING
    line on every run); a moving mesh and surface are given, so nothing is meshed."""
    from tests.app.test_fuzz import label_arrays
    from tests.helpers.meshes import ball_surface, cube_with_organ

    mov, ref = (sitk.GetImageFromArray(a.astype(np.int32)) for a in label_arrays())
    given = RegistrationInputs(mov, ref, moving_image=image(origin=(6.5, 0.0, 0.0)), moving_mesh=cube_with_organ(),
                               reference_surfaces={2: ball_surface((6.0, 6.0, 6.0), 2.9)})
    prepared = read_inputs(given, RegistrationSettings().replace(fixed_labels=(5,)), MeshingSettings())
    assert prepared.warnings == ("the moving image covers 80% of the moving label image (image x 6.5..35.5, y 0..29, "
                                 "z 0..28 mm; labels x 0..29, y 0..29, z 0..14 mm): about 20% of warped_image will be "
                                 "fill, and an image term sees only the rest",)
