"""What image headers say, checked before ITK reads the image (taoreg.imaging.headers): a
voxel spacing that is not finite and positive in a NIfTI-1 or -2, MetaImage or NRRD header,
and the end of a NIfTI file's voxels."""
import gzip
import struct

import numpy as np
import pytest
import SimpleITK as sitk

from taoreg.errors import InputError
from taoreg.imaging.io import read_image, read_labels
from tests.imaging.test_io import write_mha


def nifti1(spacing, gz=False):
    """A NIfTI-1 file's bytes, with its pixdim[1..3] set to `spacing` after writing."""
    buf = bytearray(gzip.decompress(_written(sitk.Image((4, 4, 4), sitk.sitkUInt8), ".nii.gz")))
    buf[80:92] = struct.pack("<3f", *spacing)
    return gzip.compress(bytes(buf)) if gz else bytes(buf)


def nifti2(spacing):
    """A NIfTI-2 file's bytes (540-byte header, 4x4x4 uint8 zeros) with pixdim[1..3] = spacing."""
    head = bytearray(544)
    struct.pack_into("<i8s", head, 0, 540, b"n+2\0\r\n\032\n")
    struct.pack_into("<hh", head, 12, 2, 8)
    struct.pack_into("<8q", head, 16, 3, 4, 4, 4, 1, 1, 1, 1)
    struct.pack_into("<8d", head, 104, 1.0, *spacing, 0, 0, 0, 0)
    struct.pack_into("<qd", head, 168, 544, 1.0)
    return bytes(head) + bytes(64)


def _written(image, ext):
    import os
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "i" + ext)
        sitk.WriteImage(image, path)
        with open(path, "rb") as fh:
            return fh.read()


@pytest.mark.parametrize("name,data,says", [
    ("zero.nii", lambda: nifti1((1.0, 0.0, 1.0)), r"pixdim\[1..3\] 1 0 1"),
    ("nan.nii.gz", lambda: nifti1((float("nan"), 1.0, 1.0), gz=True), r"pixdim\[1..3\] nan 1 1"),
    ("inf.nii", lambda: nifti1((1.0, 1.0, float("inf"))), r"pixdim\[1..3\] 1 1 inf"),
    ("negative.nii", lambda: nifti1((1.0, -2.0, 1.0)), r"pixdim\[1..3\] 1 -2 1"),
    ("zero2.nii", lambda: nifti2((0.5, 0.0, 0.5)), r"pixdim\[1..3\] 0.5 0 0.5"),
], ids=["zero", "nan", "inf", "negative", "nifti2"])
def test_a_nifti_pixdim_that_is_not_a_positive_number_is_refused(tmp_path, name, data, says):
    """ITK's NIfTI reader reads a pixdim of 0, NaN or inf as 1 mm, and a negative one as
    positive with the axis flipped: an image on a made-up grid.  The header is checked first."""
    (tmp_path / name).write_bytes(data())
    with pytest.raises(InputError, match=rf"^cannot read moving labels image {tmp_path / name}: the voxel spacing "
                                         rf"in its header \({says}\) must be finite and positive$"):
        read_image(str(tmp_path / name), "moving labels")
    if name == "zero2.nii":  # with a good spacing, what this SimpleITK makes of NIfTI-2
        (tmp_path / name).write_bytes(nifti2((0.5, 0.5, 0.5)))
        try:
            assert read_image(str(tmp_path / name), "moving labels").GetSpacing() == (0.5, 0.5, 0.5)
        except InputError as exc:
            assert str(exc).endswith("it is a NIfTI-2 file, which this SimpleITK may not read (save it as "
                                     "NIfTI-1, .mha or .nrrd)")


def test_negative_metaimage_and_nan_or_negative_nrrd_spacings_are_refused(tmp_path):
    """MetaImage's and NRRD's readers take a negative spacing as positive with the axis
    flipped, NRRD's reads `spacings: nan` as 1 mm; NRRD's space directions (vectors, whose
    sign is a direction) stay accepted."""
    cases = [(write_mha(tmp_path / "negative.mha", ElementSpacing="1 -2 1"), "ElementSpacing 1 -2 1")]
    for name, spacings in (("nan.nrrd", "1 nan 2"), ("negative.nrrd", "-1 1 2")):
        (tmp_path / name).write_bytes(f"NRRD0004\ntype: unsigned char\ndimension: 3\nsizes: 2 2 2\n"
                                      f"spacings: {spacings}\nencoding: raw\n\n".encode() + bytes(8))
        cases.append((str(tmp_path / name), f"spacings {spacings}"))
    for path, says in cases:
        with pytest.raises(InputError, match=rf"^cannot read reference labels image {path}: the voxel spacing in "
                                             rf"its header \({says}\) must be finite and positive$"):
            read_image(path, "reference labels")
    flipped = sitk.Image((2, 2, 2), sitk.sitkUInt8)
    flipped.SetDirection((1, 0, 0, 0, -1, 0, 0, 0, 1))
    flipped.SetSpacing((1.0, 2.0, 3.0))
    sitk.WriteImage(flipped, str(tmp_path / "flipped.nrrd"))
    assert b"(0,-2,0)" in (tmp_path / "flipped.nrrd").read_bytes()
    back = read_image(str(tmp_path / "flipped.nrrd"), "reference labels")
    assert back.GetSpacing() == (1.0, 2.0, 3.0) and back.GetDirection()[4] == -1.0
    # and the vector axis of a vector image has no spacing: NaN there is no spacing of the grid
    (tmp_path / "vector.nrrd").write_bytes(b"NRRD0004\ntype: unsigned char\ndimension: 4\nsizes: 3 2 2 2\n"
                                           b"spacings: nan 1 1 2\nkinds: vector domain domain domain\n"
                                           b"encoding: raw\n\n" + bytes(24))
    back = read_image(str(tmp_path / "vector.nrrd"), "moving image")
    assert back.GetSpacing() == (1.0, 1.0, 2.0) and back.GetNumberOfComponentsPerPixel() == 3


def test_bytes_after_the_voxels_are_not_voxels(tmp_path):
    """The scan for NaN and infinite voxels stops at the header's voxel count: a NaN in bytes
    after them (an appended block, a tool's padding) is no voxel of the image."""
    arr = np.ones((4, 5, 6), np.float32)
    path = str(tmp_path / "labels.nii")
    sitk.WriteImage(sitk.GetImageFromArray(arr), path)
    with open(path, "ab") as fh:
        fh.write(struct.pack("<f", float("nan")) * 8)
    image, labels = read_labels(path, "moving labels")
    assert labels.shape == (4, 5, 6) and np.all(labels == 1)
