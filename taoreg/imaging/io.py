"""Reading and writing images with SimpleITK, refusing what cannot be used with one line.

Coordinates are ITK physical coordinates in mm (LPS); see taoreg.grid.  What a
file's header says is checked before ITK reads it (imaging.headers: spacing, truncation,
NaN voxels of NIfTI files); the image ITK read is checked here (geometry, finite voxels,
integer labels).  Writes are atomic: a file is written under a temporary name in its folder
and renamed into place, and read back before it is.
"""
import os
import re
import shutil
import tempfile

import numpy as np
import SimpleITK as sitk

from ..errors import InputError
from ..output import fsync, write_atomically
from ..quiet import captured_stderr
from . import dicom, headers
from .headers import CHUNK

# Formats whose header and data are separate files (the header names the data file, so
# they are written into a temporary folder under their final names).
TWO_FILE = (".mhd", ".hdr", ".nhdr")


def _sitk_reason(exc):
    """A one-line reason from a SimpleITK/ITK error, which spans many lines with source paths."""
    text = str(exc)
    known = (("Zero-valued spacing", "the voxel spacing is zero or not a number"),
             ("Bad direction", "the direction matrix is singular"),
             ("Unable to determine ImageIO reader", "not an image file in a format SimpleITK reads "
              "(unknown format or corrupt file)"),
             ("Unable to determine ImageIO writer", "SimpleITK cannot write this format (use "
              ".nii.gz, .mha or .nrrd)"),
             ("Numerical result out of range", "a header value is out of range"),
             ("MetaImageIO", "not a valid MetaImage file (truncated or corrupt)"))
    for key, reason in known:
        if key in text:
            return reason
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    # NRRD's reader explains itself in its last "[nrrd] function: reason" line.
    nrrd = [ln for ln in lines if ln.startswith("[nrrd]") and not ln.endswith((":", "trouble"))]
    if nrrd:
        return nrrd[-1].split(":", 1)[-1].strip()
    for ln in reversed(lines):
        m = re.search(r"(?:ITK |itk::|sitk::)ERROR:\s*(?:\w+\(0x[0-9a-f]+\):\s*)?(.*)", ln)
        if m and m.group(1):
            return m.group(1)
    return lines[-1] if lines else "unknown error"


def _nonfinite_voxel(image):
    """(x, y, z, value) of the first NaN or infinite voxel of a floating-point SimpleITK
    image (any component), or None."""
    array = sitk.GetArrayViewFromImage(image)
    if not np.issubdtype(array.dtype, np.floating) and not np.issubdtype(array.dtype, np.complexfloating):
        return None
    flat = array.reshape(-1)
    per_voxel = image.GetNumberOfComponentsPerPixel()
    for s in range(0, len(flat), CHUNK):
        finite = np.isfinite(flat[s:s + CHUNK])
        if not finite.all():
            i = s + int(np.argmin(finite))
            z, y, x = np.unravel_index(i // per_voxel, array.shape[:3])
            return int(x), int(y), int(z), complex(flat[i]) if np.iscomplexobj(flat) else float(flat[i])
    return None


def _refuse_nonfinite(where, voxel, labels):
    """The InputError of a NaN or infinite voxel (x, y, z, value) of an image named `where`."""
    x, y, z, value = voxel
    if labels:
        return InputError(f"{where} holds non-integer values (e.g. {value!r} at voxel x={x}, y={y}, z={z}); "
                          f"labels must be integers")
    return InputError(f"{where} holds a value that is not finite ({value!r} at voxel x={x}, y={y}, z={z}); "
                      f"intensities must be finite numbers")


def header_size(path):
    """(size, bytes of its voxels) of an image file from its header alone; RuntimeError
    (SimpleITK's) for a file it cannot read."""
    reader = sitk.ImageFileReader()
    reader.SetFileName(path)
    reader.ReadImageInformation()
    size = reader.GetSize()
    pixel = sitk.Image([1] * reader.GetDimension(), reader.GetPixelID(), reader.GetNumberOfComponents())
    voxels = int(np.prod(size, dtype=np.float64))
    return size, voxels * reader.GetNumberOfComponents() * pixel.GetSizeOfPixelComponent()


def _check_fits_in_memory(path, what, slices=1, where=None):
    """Refuse, from its header, an image whose voxels need more memory than the machine has
    available (/proc/meminfo MemAvailable; nothing is checked where that is unknown); slices:
    the files of a DICOM series, each as large as this one (where: how messages name it)."""
    size, need = header_size(path)
    if slices > 1:
        size, need = (*size[:2], slices), need * slices
    free = _available_memory()
    if free is not None and need > free:
        raise InputError(f"cannot read {where or f'{_called(what)} {path}'}: its header says {size} voxels "
                         f"({need / 2**30:.1f} GB), more than the {free / 2**30:.1f} GB of memory available")


def _available_memory():
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def check_geometry(image, where):
    """Refuse an image that is not 3-D or whose spacing, origin or direction is unusable."""
    if image.GetDimension() != 3:
        raise InputError(f"{where} is {image.GetDimension()}-D ({_size_text(image.GetSize())} voxels); a 3-D "
                         f"image is needed")
    spacing = np.array(image.GetSpacing())
    if not np.all(np.isfinite(spacing)) or np.any(spacing <= 0):
        raise InputError(f"{where}: the voxel spacing {tuple(spacing.tolist())} must be finite "
                         f"and positive")
    origin = np.array(image.GetOrigin())
    if not np.all(np.isfinite(origin)):
        raise InputError(f"{where}: the origin {tuple(origin.tolist())} is not finite")
    direction = np.array(image.GetDirection()).reshape(3, 3)
    if not np.all(np.isfinite(direction)):
        raise InputError(f"{where}: the direction matrix has non-finite entries")
    if abs(np.linalg.det(direction)) < 1e-6:
        raise InputError(f"{where}: the direction matrix is singular")
    if min(image.GetSize()) < 1:
        raise InputError(f"{where} has no voxels")


def check_volume(image, where):
    """Refuse an image with a single voxel along an axis (a 2-D slice saved as a volume, one
    DICOM file): a 3-D registration needs a volume; a warped image on such a grid was all
    fill (98.6% of a 97 x 107 x 1 DICOM slice's)."""
    size = image.GetSize()
    if min(size) == 1:
        flat = "xyz"[size.index(1)]
        dicom_file = image.HasMetaDataKey("0020|000e")  # a Series Instance UID: read from one DICOM file
        raise InputError(f"{where} is a single slice ({_size_text(size)} voxels, one along {flat}): a 3-D "
                         f"registration needs a volume of at least 2 voxels along every axis"
                         f"{'; a DICOM file is one slice: give the folder of its series' if dicom_file else ''}")


def _size_text(size):
    return " x ".join(str(n) for n in size)


def _called(what):
    """How messages call an input image: "moving labels" -> "moving labels image"; "moving
    image" stays as it is."""
    return what if what.endswith("image") else f"{what} image"


def image_input(image, what, series=()):
    """An image given as a file name or a DICOM series folder (read and checked; series:
    the UIDs that choose among a folder's series, dicom.series_files) or as a SimpleITK
    image (checked: its geometry, a volume, and every voxel finite)."""
    if isinstance(image, sitk.Image):
        check_geometry(image, _called(what))
        check_volume(image, _called(what))
        bad = _nonfinite_voxel(image)
        if bad is not None:
            raise _refuse_nonfinite(_called(what), bad, labels=False)
        return image
    return read_image(os.fspath(image), what, series=series)


def labels_input(image, what, series=()):
    """(image, array [z, y, x]) of a label image given as a file name, a DICOM series folder
    or a SimpleITK image."""
    if isinstance(image, sitk.Image):
        check_geometry(image, _called(what))
        check_volume(image, _called(what))
        return as_labels(image, _called(what))
    return read_labels(os.fspath(image), what, series)


def read_image(path, what, labels=False, series=()):
    """Read a 3-D image with SimpleITK, from a file or a DICOM series folder (dicom; series:
    the UIDs that choose among a folder's series); `what` names it in messages ("moving
    labels", "moving image").  Refused with one line: a header whose voxel spacing is not
    finite and positive, a NIfTI file cut short, more voxels than the memory holds (all
    before ITK reads the voxels), a geometry check_geometry refuses, a single slice
    (check_volume), a folder that is not one DICOM series, and a NaN or infinite voxel
    (read from the file itself for NIfTI, whose reader turns them into 0); labels: the
    message says that labels must be integers."""
    where = f"{_called(what)} {path}"
    h = None
    if os.path.isdir(path):
        image = _read_series(path, what, where, series)
    else:
        image, h = _read_file(path, what, where)
    check_geometry(image, where)
    check_volume(image, where)
    # a NIfTI file's voxels from the file (ITK made its NaN and inf 0), any other's as read
    bad = headers.nifti_nonfinite_voxel(path, h) if h is not None else _nonfinite_voxel(image)
    if bad is not None:
        raise _refuse_nonfinite(where, bad, labels)
    return image


def _read_file(path, what, where):
    """(image, its NIfTI header or None) of an image file, or an InputError saying why not."""
    if not os.path.isfile(path):
        raise InputError(f"{where} {'is not a file' if os.path.lexists(path) else 'does not exist'}")
    # before the voxels are read: a 69-byte file whose header claims 1 GB made ITK allocate
    # the 1 GB first and fail after; ITK makes a spacing of 0 or NaN 1 mm without a word
    h = headers.nifti_header(path)  # once: the checks below, and the voxels' scan after ITK's read
    short = headers.nifti_shortfall(path, h) or headers.header_spacing(path, h)
    if short:
        raise InputError(f"cannot read {where}: {short}")
    try:
        with captured_stderr():  # ITK's MetaIO/NIfTI readers complain on the console
            _check_fits_in_memory(path, what)
            image = sitk.ReadImage(path)
    except RuntimeError as exc:
        reason = _sitk_reason(exc)
        if h is not None and h["version"] == 2:
            reason += "; it is a NIfTI-2 file, which this SimpleITK may not read (save it as NIfTI-1, .mha or .nrrd)"
        raise InputError(f"cannot read {where}: {reason}") from None
    return image, h


def _read_series(path, what, where, series):
    """The volume of the DICOM series in a folder (dicom.series_files chooses it)."""
    files = dicom.series_files(path, where, series)
    try:
        with captured_stderr():
            _check_fits_in_memory(files[0], what, slices=len(files), where=where)
            return dicom.read_series(files)
    except RuntimeError as exc:
        raise InputError(f"cannot read {where} (a DICOM series of {len(files)} files): {_sitk_reason(exc)}") from None


def read_labels(path, what, series=()):
    """A label image file or DICOM series folder: (image with an integer pixel type, its
    array [z, y, x]).

    A floating-point image is accepted when every voxel holds an integer (some tools save
    label maps as float); it is converted to 32-bit integers."""
    image = read_image(path, what, labels=True, series=series)
    return as_labels(image, f"{_called(what)} {path}")


def as_labels(image, where):
    """(image with an integer pixel type, its array [z, y, x]) of a label image, or an
    InputError naming it (`where`) for one that holds anything but integer labels."""
    if image.GetNumberOfComponentsPerPixel() != 1:
        raise InputError(f"{where} has {image.GetNumberOfComponentsPerPixel()} components per "
                         f"voxel; a label image has one")
    array = sitk.GetArrayFromImage(image)
    if np.issubdtype(array.dtype, np.integer):
        if array.size and array.dtype.itemsize >= 4:  # a label beyond 32 bits would wrap in the mesh
            lo, hi = int(array.min()), int(array.max())
            if lo < np.iinfo(np.int32).min or hi > np.iinfo(np.int32).max:
                big = hi if hi > np.iinfo(np.int32).max else lo
                raise InputError(f"{where} holds label {big}: labels must be 32-bit integers")
        return image, array
    if not np.issubdtype(array.dtype, np.floating):
        raise InputError(f"{where}: pixel type {image.GetPixelIDTypeAsString()} is not a label type")
    flat = array.reshape(-1)
    limit = float(np.iinfo(np.int32).max)
    for s in range(0, len(flat), CHUNK):
        v = flat[s:s + CHUNK]
        with np.errstate(invalid="ignore"):
            bad = ~(np.isfinite(v) & (v == np.round(v)) & (np.abs(v) <= limit))
        if bad.any():
            i = s + int(np.argmax(bad))
            z, y, x = np.unravel_index(i, array.shape)
            raise InputError(f"{where} holds non-integer values (e.g. {float(flat[i])!r} at voxel "
                             f"x={x}, y={y}, z={z}); labels must be integers")
    labels = array.astype(np.int32)
    out = sitk.GetImageFromArray(labels)
    out.CopyInformation(image)
    return out, labels


def verify_written(image, tmp, path):
    """Read a written image back and compare it with what was meant, before it is renamed
    into place; fsync it.  ITK's writers do not always raise when the disk fills or a file
    size limit (ulimit -f) cuts a file: a truncated displacement field then read back with
    zeros in place of the lost voxels (its z component zero in 43% of them)."""
    try:
        with captured_stderr():
            back = sitk.ReadImage(tmp)
            if tmp.lower().endswith((".nii", ".nii.gz")):
                short = headers.nifti_shortfall(tmp)
                if short:
                    raise RuntimeError(short)
    except RuntimeError as exc:
        raise InputError(f"cannot write image {path}: it does not read back ({_sitk_reason(exc)}); "
                         f"is the disk full or a file size limit (ulimit -f) set?") from None
    if back.GetPixelID() != image.GetPixelID():
        back = sitk.Cast(back, image.GetPixelID())
    if back.GetSize() != image.GetSize() or sitk.Hash(back) != sitk.Hash(image):
        raise InputError(f"cannot write image {path}: what reads back differs from what was written; "
                         f"is the disk full or a file size limit (ulimit -f) set?")
    folder = os.path.dirname(os.path.abspath(tmp))
    # a two-file format sits alone in its temporary folder: its header and its data
    for name in os.listdir(folder) if headers.image_ext(tmp) in TWO_FILE else [os.path.basename(tmp)]:
        fsync(os.path.join(folder, name))


def write_image(image, path, compress=True, notes=None):
    """Write an image atomically: under a temporary name in the same folder, then renamed.

    notes: what the image holds (units, direction), set as its ITK_FileNotes, which NIfTI
    files keep in their `descrip` field (80 characters).  Formats with separate header and
    data files (.mhd, .hdr, .nhdr) are written into a temporary folder under their final
    names, then moved, the header last."""
    ext = headers.image_ext(path)
    if notes:
        image.SetMetaData("ITK_FileNotes", notes[:80])

    def write(tmp):
        try:
            with captured_stderr():  # ITK's writers print their errors as well as (or instead of) raising
                sitk.WriteImage(image, tmp, compress)
        except RuntimeError as exc:
            raise InputError(f"cannot write image {path}: {_sitk_reason(exc)}") from None
        verify_written(image, tmp, path)

    if ext not in TWO_FILE:
        write_atomically(path, os.path.basename(path)[-len(ext):] if ext else "", write)
        return
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise InputError(f"cannot write {path}: folder {folder} does not exist")
    tmpdir = tempfile.mkdtemp(prefix=".taoreg-", dir=folder)
    try:
        write(os.path.join(tmpdir, os.path.basename(path)))
        header = os.path.basename(path)
        for name in sorted(os.listdir(tmpdir), key=lambda n: n == header):
            os.replace(os.path.join(tmpdir, name), os.path.join(folder, name))
    except OSError as exc:
        raise InputError(f"cannot write {path}: {exc.strerror or exc}") from None
    finally:
        shutil.rmtree(tmpdir, ignore_errors=True)


def write_transform(field, path):
    """The displacement field as an ITK DisplacementFieldTransform file (.h5): what
    SimpleITK's ReadTransform, 3D Slicer and antsApplyTransforms load as a transform, in the
    field's convention (reference point y -> moving point y + D(y)).  Written atomically."""
    def write(tmp):
        # the transform takes its image over (leaving the argument empty): give it a copy
        transform = sitk.DisplacementFieldTransform(sitk.Cast(field, sitk.sitkVectorFloat64))
        try:
            with captured_stderr():
                sitk.WriteTransform(transform, tmp)
        except RuntimeError as exc:
            raise InputError(f"cannot write transform {path}: {_sitk_reason(exc)}") from None

    write_atomically(path, ".h5", write)
