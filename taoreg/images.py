"""Images, landmarks and displacement fields, in ITK's conventions, with SimpleITK.

Coordinates are ITK physical coordinates in mm (LPS): the centre of voxel index (i, j, k)
is origin + direction @ (spacing * (i, j, k)).  Flat voxel indices follow SimpleITK's
buffer order, x fastest; numpy arrays from SimpleITK are indexed [z, y, x].

The displacement field written for a registration follows ITK's resampling convention: it
lives on the reference (fixed) image grid and maps each reference point y to the moving
point y + D(y) whose intensity it receives, so that sitk.Resample of the moving image with
sitk.DisplacementFieldTransform(D) gives the moving image registered onto the reference.
"""
import csv
import math
import os
import re
import shutil
import tempfile

import numpy as np
import SimpleITK as sitk

from .errors import InputError
from .output import public_mode
from .quiet import captured_stderr
from .locate import TetLocator

# Voxels handled at once when building fields and checking labels.
CHUNK = 1 << 20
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


def _nifti_shortfall(path):
    """Why a NIfTI file's voxel data is cut short (a one-line reason), or None.

    ITK's NIfTI reader fills missing voxels with zeros without a word, so a truncated
    download would pass for an image."""
    import gzip
    import struct
    import zlib

    gz = path.lower().endswith(".nii.gz")
    if not (gz or path.lower().endswith(".nii")):
        return None
    try:
        with (gzip.open(path, "rb") if gz else open(path, "rb")) as fh:
            head = fh.read(540)
    except (OSError, EOFError, zlib.error):
        return None  # SimpleITK read it; leave the verdict to it
    for order in "<>":
        if len(head) >= 348 and struct.unpack(order + "i", head[:4])[0] == 348:
            dims = struct.unpack(order + "8h", head[40:56])
            bitpix = struct.unpack(order + "h", head[72:74])[0]
            offset = int(struct.unpack(order + "f", head[108:112])[0])
            break
        if len(head) >= 540 and struct.unpack(order + "i", head[:4])[0] == 540:
            dims = struct.unpack(order + "8q", head[16:80])
            bitpix = struct.unpack(order + "h", head[14:16])[0]
            offset = struct.unpack(order + "q", head[168:176])[0]
            break
    else:
        return None
    if not 1 <= dims[0] <= 7:
        return None
    expected = max(offset, 352) + int(np.prod([max(d, 1) for d in dims[1:dims[0] + 1]])) * bitpix // 8
    if not gz:
        found = os.path.getsize(path)
        return f"the file is truncated ({found} of {expected} bytes)" if found < expected else None
    # The gzip trailer holds the data size mod 2^32; only when it disagrees (a cut file, or
    # several gzip members) is the whole stream decompressed to count.
    with open(path, "rb") as fh:
        fh.seek(-4, os.SEEK_END)
        if struct.unpack("<I", fh.read(4))[0] == expected % 2**32:
            return None
    found = 0
    try:
        with gzip.open(path, "rb") as fh:
            while True:
                block = fh.read(1 << 22)
                if not block:
                    break
                found += len(block)
    except (OSError, EOFError, zlib.error):
        return f"the compressed data is cut short or corrupt (expected {expected} bytes)"
    return f"the file is truncated ({found} of {expected} bytes)" if found < expected else None


def check_geometry(image, where):
    """Refuse an image that is not 3-D or whose spacing, origin or direction is unusable."""
    if image.GetDimension() != 3:
        raise InputError(f"{where} is {image.GetDimension()}-D; a 3-D image is needed")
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


def read_image(path, what):
    """Read a 3-D image with SimpleITK; `what` names it in messages ("moving labels")."""
    if not os.path.isfile(path):
        raise InputError(f"{what} image {path} does not exist")
    try:
        with captured_stderr():  # ITK's MetaIO/NIfTI readers complain on the console
            image = sitk.ReadImage(path)
    except RuntimeError as exc:
        raise InputError(f"cannot read {what} image {path}: {_sitk_reason(exc)}") from None
    short = _nifti_shortfall(path)
    if short:
        raise InputError(f"cannot read {what} image {path}: {short}")
    check_geometry(image, f"{what} image {path}")
    return image


def read_labels(path, what):
    """A label image: (image with an integer pixel type, its array [z, y, x]).

    A floating-point image is accepted when every voxel holds an integer (some tools save
    label maps as float); it is converted to 32-bit integers."""
    image = read_image(path, what)
    where = f"{what} image {path}"
    if image.GetNumberOfComponentsPerPixel() != 1:
        raise InputError(f"{where} has {image.GetNumberOfComponentsPerPixel()} components per "
                         f"voxel; a label image has one")
    array = sitk.GetArrayFromImage(image)
    if np.issubdtype(array.dtype, np.integer):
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


def _geometry(image):
    return (np.array(image.GetOrigin()), np.array(image.GetDirection()).reshape(3, 3)
            * np.array(image.GetSpacing())[None, :], np.array(image.GetSize(), dtype=np.int64))


def direction_matrix(image):
    """The image's direction cosines as a 3 x 3 matrix (columns: the index axes in physical space)."""
    return np.array(image.GetDirection(), dtype=np.float64).reshape(3, 3)


def voxel_centres(image, start=0, stop=None, out=None):
    """Physical coordinates (k, 3) of the voxel centres of flat indices start..stop-1
    (x fastest, as SimpleITK stores them), so that callers can work in chunks.  `out` is an
    optional (>= k, 3) buffer to fill."""
    origin, m, size = _geometry(image)
    total = int(np.prod(size))
    stop = total if stop is None else stop
    if not 0 <= start <= stop <= total:
        raise ValueError(f"voxel range {start}..{stop} outside 0..{total}")
    k = stop - start
    res = np.empty((k, 3)) if out is None else out[:k]
    f = np.arange(start, stop, dtype=np.int64)
    i = (f % size[0]).astype(np.float64)
    f //= size[0]
    j = (f % size[1]).astype(np.float64)
    f //= size[1]
    res[:] = origin
    for idx, col in ((i, 0), (j, 1), (f.astype(np.float64), 2)):
        res += idx[:, None] * m[:, col]
    return res


def physical_bounds(image):
    """Axis-aligned box (lo (3,), hi (3,)) in physical space of the image's voxel centres."""
    origin, m, size = _geometry(image)
    corners = np.array(np.meshgrid(*[[0, s - 1] for s in size], indexing="ij")).reshape(3, -1).T
    p = origin + corners @ m.T
    return p.min(axis=0), p.max(axis=0)


def overlap(a, b):
    """Whether two boxes intersect; each is an image (the box of its voxel centres) or a
    (lo, hi) pair, e.g. (points.min(0), points.max(0)) of a mesh."""
    (alo, ahi), (blo, bhi) = [physical_bounds(x) if isinstance(x, sitk.Image)
                              else (np.asarray(x[0], float), np.asarray(x[1], float)) for x in (a, b)]
    return bool(np.all(alo <= bhi) and np.all(blo <= ahi))


def read_landmarks(path):
    """Landmarks from a CSV file with a header holding columns x, y, z (physical mm, LPS),
    in any order and any case; other columns (e.g. name) are kept.

    Returns (points (k, 3), extra): extra is a list with, for each landmark, a dict of its
    other columns (header name -> text).  Blank lines and lines starting with # are skipped.
    """
    where = f"landmark file {path}"
    if not os.path.isfile(path):
        raise InputError(f"{where} does not exist")
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            rows = [(n, row) for n, row in _csv_rows(fh)]
    except UnicodeDecodeError:
        raise InputError(f"{where} is not a text CSV file") from None
    except csv.Error as exc:
        raise InputError(f"{where}: malformed CSV ({exc})") from None
    if not rows:
        raise InputError(f"{where} is empty; it needs a header line x,y,z and one line per landmark")
    line, header = rows[0]
    names = [h.strip() for h in header]
    lower = [h.lower() for h in names]
    if all(_is_number(h) for h in names):
        raise InputError(f"{where}: the first line must be a header naming the columns x,y,z "
                         f"(found numbers: {','.join(names)})")
    dup = sorted({h for h in lower if lower.count(h) > 1})
    if dup:
        raise InputError(f"{where}: column {dup[0]!r} appears more than once in the header")
    missing = [c for c in "xyz" if c not in lower]
    if missing:
        raise InputError(f"{where}: the header has no column {', '.join(missing)}; it must name "
                         f"columns x,y,z (found: {','.join(names)})")
    cols = [lower.index(c) for c in "xyz"]
    others = [i for i in range(len(names)) if i not in cols]
    if len(rows) == 1:
        raise InputError(f"{where} has a header but no landmarks")
    points = np.empty((len(rows) - 1, 3))
    extra = []
    for r, (line, row) in enumerate(rows[1:]):
        if len(row) != len(names):
            raise InputError(f"{where}, line {line}: {len(row)} fields, but the header has "
                             f"{len(names)}")
        for c, i in enumerate(cols):
            text = row[i].strip()
            try:
                v = float(text)
            except ValueError:
                raise InputError(f"{where}, line {line}: {'xyz'[c]} value {text!r} is not a "
                                 f"number") from None
            if not math.isfinite(v):
                raise InputError(f"{where}, line {line}: {'xyz'[c]} value {text!r} is not finite")
            points[r, c] = v
        extra.append({names[i]: row[i].strip() for i in others})
    return points, extra


def _csv_rows(fh):
    reader = csv.reader(fh)
    for row in reader:
        if not row or all(not f.strip() for f in row) or row[0].lstrip().startswith("#"):
            continue
        yield reader.line_num, row


def _is_number(text):
    try:
        float(text)
        return True
    except ValueError:
        return False


def write_landmarks(path, points, names=None):
    """Write landmarks (k, 3) as CSV x,y,z[,name], atomically, with digits enough to read
    back the same doubles."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"landmarks must have shape (k, 3), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"{int((~np.all(np.isfinite(p), axis=1)).sum())} landmarks are not finite")
    if names is not None and len(names) != len(p):
        raise ValueError(f"{len(names)} names for {len(p)} landmarks")

    def write(tmp):
        with open(tmp, "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh, lineterminator="\n")
            w.writerow(["x", "y", "z"] + (["name"] if names is not None else []))
            for k, row in enumerate(p):
                name = [str(names[k])] if names is not None else []
                w.writerow([repr(float(v)) for v in row] + name)

    _atomic(path, ".csv", write)


def _image_ext(path):
    name = os.path.basename(path).lower()
    if name.endswith(".gz") and "." in name[:-3]:
        return os.path.splitext(name[:-3])[1] + ".gz"
    return os.path.splitext(name)[1]


def _atomic(path, ext, write):
    """Call write(temporary path) in the folder of `path`, then rename into place; the
    temporary name ends with the real extension `ext` (writers pick formats by it)."""
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise InputError(f"cannot write {path}: folder {folder} does not exist")
    stem = os.path.basename(path)[:len(os.path.basename(path)) - len(ext)]
    fd, tmp = tempfile.mkstemp(prefix=f".{stem}.", suffix=".tmp" + ext, dir=folder)
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, public_mode())  # mkstemp makes it private; a result is not
        os.replace(tmp, path)
    except OSError as exc:
        raise InputError(f"cannot write {path}: {exc.strerror or exc}") from None
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def write_image(image, path, compress=True):
    """Write an image atomically: under a temporary name in the same folder, then renamed.

    Formats with separate header and data files (.mhd, .hdr, .nhdr) are written into a
    temporary folder under their final names, then moved, the header last."""
    ext = _image_ext(path)

    def write(tmp):
        try:
            sitk.WriteImage(image, tmp, compress)
        except RuntimeError as exc:
            raise InputError(f"cannot write image {path}: {_sitk_reason(exc)}") from None

    if ext not in TWO_FILE:
        _atomic(path, os.path.basename(path)[-len(ext):] if ext else "", write)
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


def _check_mesh_arrays(points, tets, U):
    points = np.asarray(points, dtype=np.float64)
    tets = np.asarray(tets, dtype=np.int64)
    U = np.asarray(U, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or U.shape != points.shape:
        raise ValueError(f"points {points.shape} and displacements {U.shape} must both be (n, 3)")
    if tets.ndim != 2 or tets.shape[1] != 4:
        raise ValueError(f"tets must have shape (m, 4), got {tets.shape}")
    return points, tets, U


def displacement_field(reference_image, points, tets, U, chunk=CHUNK):
    """The ITK displacement field of a mesh deformation, on the reference image's grid.

    The mesh (points, tets) is the moving anatomy; U (n, 3) moves its nodes onto the
    reference.  For each reference voxel centre y the deformed mesh (points + U) is searched
    for the tetrahedron holding y; the barycentric pre-image of y in the undeformed mesh is
    x = sum(bary * points[tet]), and D(y) = x - y, so that TransformPoint(y) = x in ITK's
    resampling convention.  Voxels outside the deformed mesh get D = 0 (the identity: the
    moving image is taken as is there).  Where the deformed mesh folds over itself, the
    tetrahedron holding y most deeply is used.

    Returns (field image of sitk.sitkVectorFloat64, same origin/spacing/direction as the
    reference; fraction of the voxels inside the deformed mesh).
    """
    points, tets, U = _check_mesh_arrays(points, tets, U)
    check_geometry(reference_image, "reference image")
    locator = TetLocator(points + U, tets)
    nx, ny, nz = reference_image.GetSize()
    total = nx * ny * nz
    field = np.empty((total, 3))
    ybuf = np.empty((min(chunk, total), 3))
    inside = 0
    for s in range(0, total, chunk):
        e = min(s + chunk, total)
        y = voxel_centres(reference_image, s, e, out=ybuf)
        cell, bary = locator.locate(y)
        x = locator.interpolate(points, cell, bary, fill=np.nan)
        hit = cell >= 0
        inside += int(hit.sum())
        d = field[s:e]
        np.subtract(x, y, out=d)
        d[~hit] = 0.0
    image = sitk.GetImageFromArray(field.reshape(nz, ny, nx, 3), isVector=True)
    del field
    image.CopyInformation(reference_image)
    return image, inside / total


INTERPOLATORS = {"linear": sitk.sitkLinear, "nearest": sitk.sitkNearestNeighbor}


def warp(moving_image, field_image, interpolator="linear", default=0):
    """The moving image resampled on the field's grid through the displacement field.

    "nearest" keeps the pixel type (labels stay labels); "linear" keeps floating types and
    gives 32-bit floats for integer images.  Points mapped outside the moving image get
    `default`."""
    if interpolator not in INTERPOLATORS:
        raise InputError(f"unknown interpolator '{interpolator}' (use linear or nearest)")
    # DisplacementFieldTransform takes the image it is given and leaves it empty: give it
    # a copy (SimpleITK copies are shared until written, so this costs nothing).
    field = sitk.Image(field_image)
    if field.GetPixelID() != sitk.sitkVectorFloat64:
        field = sitk.Cast(field, sitk.sitkVectorFloat64)
    transform = sitk.DisplacementFieldTransform(field)
    pixel = moving_image.GetPixelID()
    if interpolator == "linear" and pixel not in (sitk.sitkFloat32, sitk.sitkFloat64,
                                                  sitk.sitkVectorFloat32, sitk.sitkVectorFloat64):
        pixel = sitk.sitkFloat32 if moving_image.GetNumberOfComponentsPerPixel() == 1 \
            else sitk.sitkVectorFloat32
    return sitk.Resample(moving_image, field_image, transform, INTERPOLATORS[interpolator],
                         float(default), pixel)


def transport_points(points_moving, mesh_points, tets, U):
    """Moving-space points carried by the mesh deformation: x + u(x), with u interpolated
    linearly in the undeformed mesh.  Returns (moved (k, 3), outside (k,) bool); points
    outside the mesh keep u = 0."""
    mesh_points, tets, U = _check_mesh_arrays(mesh_points, tets, U)
    p = np.asarray(points_moving, dtype=np.float64).reshape(-1, 3)
    locator = TetLocator(mesh_points, tets)
    cell, bary = locator.locate(p)
    u = locator.interpolate(U, cell, bary, fill=0.0)
    return p + u, cell < 0
