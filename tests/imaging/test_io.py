"""Image files: every unusable image refused with one line naming it, labels, atomic writes."""
import gzip
import struct

import numpy as np
import pytest
import SimpleITK as sitk

from taoreg.errors import InputError
from taoreg.imaging.io import check_geometry, read_image, read_labels, write_image
from taoreg.imaging.landmarks import write_landmarks

RNG = np.random.default_rng(20100414)


def write_mha(path, **fields):
    header = dict(ObjectType="Image", NDims="3", DimSize="2 2 2", ElementType="MET_UCHAR",
                  ElementSpacing="1 1 1", Offset="0 0 0", TransformMatrix="1 0 0 0 1 0 0 0 1",
                  ElementDataFile="LOCAL")
    header.update(fields)
    with open(path, "wb") as fh:
        fh.write("".join(f"{k} = {v}\n" for k, v in header.items()).encode())
        fh.write(bytes(8))
    return str(path)


def test_read_image_bad_inputs(tmp_path):
    ok = sitk.Image((4, 4, 4), sitk.sitkInt16)
    ok.SetSpacing((0.5, 0.5, 2.0))
    write_image(ok, str(tmp_path / "ok.nii.gz"))
    image = read_image(str(tmp_path / "ok.nii.gz"), "reference")
    assert image.GetSize() == (4, 4, 4) and image.GetSpacing() == (0.5, 0.5, 2.0)

    cases = []
    cases.append((str(tmp_path / "missing.nii.gz"),
                  "moving labels image .*missing.nii.gz does not exist"))
    (tmp_path / "garbage.nii.gz").write_bytes(RNG.integers(0, 256, 400, dtype=np.uint8).tobytes())
    cases.append((str(tmp_path / "garbage.nii.gz"), "cannot read moving labels image .*garbage.nii.gz: "
                  "not an image file"))
    sitk.WriteImage(sitk.Image((5, 5), sitk.sitkUInt8), str(tmp_path / "flat.nii.gz"))
    cases.append((str(tmp_path / "flat.nii.gz"), "flat.nii.gz is 2-D; a 3-D image is needed"))
    # MetaImage headers are text: a spacing of NaN or zero is refused from the header
    for name, spacing in (("nan.mha", "nan 1 1"), ("zero.mha", "1 0 1")):
        cases.append((write_mha(tmp_path / name, ElementSpacing=spacing),
                      rf"{name}: the voxel spacing in its header \(ElementSpacing {spacing}\) must be finite and "
                      rf"positive"))
    cases.append((write_mha(tmp_path / "singular.mha", TransformMatrix="1 0 0 1 0 0 0 0 1"),
                  "singular.mha: the direction matrix is singular"))
    nan_origin = sitk.Image((3, 3, 3), sitk.sitkUInt8)
    nan_origin.SetOrigin((float("nan"), 0.0, 0.0))
    sitk.WriteImage(nan_origin, str(tmp_path / "origin.nii"))
    cases.append((str(tmp_path / "origin.nii"),
                  r"origin.nii: the origin \(nan, 0.0, 0.0\) is not finite"))
    # NIfTI's sform is binary: put a NaN in its first row.
    raw = bytearray((tmp_path / "ok.nii.gz").read_bytes())
    raw = bytearray(gzip.decompress(bytes(raw)))
    raw[280:284] = struct.pack("<f", float("nan"))
    (tmp_path / "nandir.nii").write_bytes(bytes(raw))
    cases.append((str(tmp_path / "nandir.nii"),
                  "nandir.nii: the direction matrix has non-finite entries"))
    # ITK's NIfTI reader fills a cut file with zeros: taoreg checks the size.
    noise = sitk.GetImageFromArray(RNG.random((20, 20, 20)).astype(np.float32))
    write_image(noise, str(tmp_path / "noise.nii.gz"))
    full = (tmp_path / "noise.nii.gz").read_bytes()
    (tmp_path / "cut.nii.gz").write_bytes(full[:len(full) // 2])
    cases.append((str(tmp_path / "cut.nii.gz"), "cut.nii.gz: the compressed data is cut short"))
    (tmp_path / "cut.nii").write_bytes(gzip.decompress((tmp_path / "ok.nii.gz").read_bytes())[:400])
    cases.append((str(tmp_path / "cut.nii"), r"cut.nii: the file is truncated \(400 of 480 bytes\)"))
    # headers that claim far more voxels than the file holds are refused before any is
    # read: ITK would allocate them all first (1 GB for a 69-byte file)
    head = bytearray(gzip.decompress((tmp_path / "ok.nii.gz").read_bytes())[:352])
    head[40:56] = struct.pack("<8h", 3, 1024, 1024, 1024, 1, 1, 1, 1)  # of 2-byte voxels
    (tmp_path / "huge.nii").write_bytes(bytes(head))
    cases.append((str(tmp_path / "huge.nii"), r"huge.nii: the file is truncated \(352 of 2147484000 bytes\)"))
    cases.append((write_mha(tmp_path / "huge.mha", DimSize="100000 100000 100000"),
                  r"huge.mha: its header says \(100000, 100000, 100000\) voxels \(931322.6 GB\), more than"))
    for path, message in cases:
        with pytest.raises(InputError, match=message):
            read_image(path, "moving labels")
    with pytest.raises(InputError, match="spacing .* must be finite and positive"):
        bad = sitk.Image((2, 2, 2), sitk.sitkUInt8)
        bad.SetSpacing((1.0, float("inf"), 1.0))
        check_geometry(bad, "test image")


def test_read_labels(tmp_path):
    a = np.zeros((3, 4, 5), dtype=np.float32)
    a[1, 2, 3] = 4
    image = sitk.GetImageFromArray(a)
    image.SetSpacing((1.0, 2.0, 3.0))
    write_image(image, str(tmp_path / "labels.mha"))
    labels, array = read_labels(str(tmp_path / "labels.mha"), "moving labels")
    assert labels.GetPixelID() == sitk.sitkInt32 and labels.GetSpacing() == (1.0, 2.0, 3.0)
    assert array.dtype == np.int32 and array[1, 2, 3] == 4 and array.sum() == 4
    a[0, 1, 2] = 2.5
    write_image(sitk.GetImageFromArray(a), str(tmp_path / "soft.nrrd"))
    with pytest.raises(InputError, match=r"soft.nrrd holds non-integer values \(e.g. 2.5 at voxel "
                                         r"x=2, y=1, z=0\)"):
        read_labels(str(tmp_path / "soft.nrrd"), "moving labels")
    # ITK's NIfTI reader turns NaN into 0: the voxels are checked in the file itself
    a[0, 1, 2] = np.nan
    for name in ("nan.nii.gz", "nan.nii"):
        sitk.WriteImage(sitk.GetImageFromArray(a), str(tmp_path / name))
        with pytest.raises(InputError, match=name + r" holds non-integer values \(e.g. nan at voxel x=2, y=1, z=0\)"):
            read_labels(str(tmp_path / name), "moving labels")
    u8 = sitk.GetImageFromArray(np.arange(24, dtype=np.uint8).reshape(2, 3, 4))
    write_image(u8, str(tmp_path / "u8.mhd"))
    written = sorted(p.name for p in tmp_path.iterdir() if p.name.startswith("u8"))
    assert written == ["u8.mhd", "u8.zraw"]
    labels, array = read_labels(str(tmp_path / "u8.mhd"), "reference labels")
    assert labels.GetPixelID() == sitk.sitkUInt8
    assert np.array_equal(array, np.arange(24).reshape(2, 3, 4))
    with pytest.raises(InputError, match="cannot write .*nowhere.*does not exist"):
        write_image(u8, str(tmp_path / "nowhere" / "x.nii.gz"))


def test_written_files_are_not_private(tmp_path):
    """Results go through a private temporary file; once in place they have the mode any new
    file gets under the umask, so that colleagues and PACS exporters can read them."""
    import os

    old = os.umask(0o022)
    try:
        write_landmarks(str(tmp_path / "p.csv"), np.zeros((2, 3)))
        write_image(sitk.Image(4, 4, 4, sitk.sitkUInt8), str(tmp_path / "i.nii.gz"))
    finally:
        os.umask(old)
    for name in ("p.csv", "i.nii.gz"):
        assert os.stat(tmp_path / name).st_mode & 0o777 == 0o644, name


WRITE_UNDER_A_FILE_SIZE_LIMIT = """
import resource, signal, sys
import numpy as np
import SimpleITK as sitk
from taoreg.errors import InputError
from taoreg.imaging.io import write_image
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # the write fails with EFBIG instead of killing us
resource.setrlimit(resource.RLIMIT_FSIZE, (200_000, 200_000))
field = sitk.GetImageFromArray(np.random.default_rng(1).normal(size=(40, 40, 40, 3)), isVector=True)
try:
    write_image(field, sys.argv[1])
except InputError as exc:
    print(exc)
    sys.exit(2)
"""


@pytest.mark.parametrize("name", ["field.nii.gz", "field.nii", "field.mha"])
def test_a_write_cut_short_by_a_file_size_limit_is_refused_and_leaves_nothing(tmp_path, name):
    """ITK's writers do not always raise when a file is cut (ulimit -f, a full disk): the
    written image is read back and compared before it is renamed into place."""
    import subprocess
    import sys

    path = tmp_path / name
    r = subprocess.run([sys.executable, "-c", WRITE_UNDER_A_FILE_SIZE_LIMIT, str(path)], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert r.stdout.startswith(f"cannot write image {path}") and "Traceback" not in r.stderr
    assert list(tmp_path.iterdir()) == []  # neither the result nor a temporary file


def nonfinite_array(value, where=(1, 2, 3)):
    """A float32 label array [z, y, x] of 0s and 2s with `value` at voxel z, y, x = where."""
    a = np.zeros((3, 4, 5), dtype=np.float32)
    a[0, 0, :2] = 2
    a[where] = value
    return a


@pytest.mark.parametrize("value", [np.inf, -np.inf, np.nan])
@pytest.mark.parametrize("name", ["labels.nii", "labels.nii.gz", "labels.hdr", "labels.mha", "labels.nrrd"])
def test_a_label_image_with_a_non_finite_voxel_is_refused(tmp_path, name, value):
    """ITK's NIfTI reader turns NaN and +-inf into 0 (background): the voxels of a NIfTI file
    (single or .hdr/.img pair) are read from the file itself; other formats keep them."""
    path = str(tmp_path / name)
    sitk.WriteImage(sitk.GetImageFromArray(nonfinite_array(value)), path)
    with pytest.raises(InputError, match=rf"moving labels image {path} holds non-integer values \(e.g. "
                                         rf"{float(value)!r} at voxel x=3, y=2, z=1\); labels must be integers$"):
        read_labels(path, "moving labels")


@pytest.mark.parametrize("value", [np.inf, -np.inf, np.nan])
@pytest.mark.parametrize("name", ["image.nii.gz", "image.mha", "image.nrrd"])
def test_an_intensity_image_with_a_non_finite_voxel_is_refused(tmp_path, name, value):
    """A NaN or inf intensity would poison the image term and the warped image: refused,
    in a file (as ITK reads it, or from the NIfTI file itself) and given as an image."""
    from taoreg.imaging.io import image_input

    a = RNG.random((3, 4, 5)).astype(np.float32)
    a[2, 0, 4] = value
    path = str(tmp_path / name)
    sitk.WriteImage(sitk.GetImageFromArray(a), path)
    says = rf"holds a value that is not finite \({float(value)!r} at voxel x=4, y=0, z=2\); intensities must be"
    with pytest.raises(InputError, match=rf"^moving image {path} {says}"):
        image_input(path, "moving image")
    with pytest.raises(InputError, match=rf"^reference image {says}"):
        image_input(sitk.GetImageFromArray(a.astype(np.float64)), "reference image")
    a[2, 0, 4] = 0.5
    sitk.WriteImage(sitk.GetImageFromArray(a), path)
    assert image_input(path, "moving image").GetSize() == (5, 4, 3)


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
