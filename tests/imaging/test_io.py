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
    cases.append((str(tmp_path / "flat.nii.gz"), r"flat.nii.gz is 2-D \(5 x 5 voxels\); a 3-D image is needed"))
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
