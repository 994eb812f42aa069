"""Voxel grids in physical space, in ITK's conventions.

Coordinates are ITK physical coordinates in mm (LPS): the centre of voxel index (i, j, k)
is origin + direction @ (spacing * (i, j, k)).  Flat voxel indices follow SimpleITK's
buffer order, x fastest; numpy arrays from SimpleITK are indexed [z, y, x].

Only the methods of the image objects are used here, and SimpleITK is imported where a
function needs it: the simulation modules (meshing among them) use these helpers and must
not load SimpleITK's libraries (tens of MB in every process that loads them).  A top-level
module, below the packages: mesh/ (meshing label images) and imaging/ both use it.
"""
import numpy as np

from .errors import InputError


def geometry(image):
    """(origin (3,), direction times spacing (3, 3), size (3,)): voxel (i, j, k) is at
    origin + M @ (i, j, k)."""
    return (np.array(image.GetOrigin()), np.array(image.GetDirection()).reshape(3, 3)
            * np.array(image.GetSpacing())[None, :], np.array(image.GetSize(), dtype=np.int64))


def direction_matrix(image):
    """The image's direction cosines as a 3 x 3 matrix (columns: the index axes in physical space)."""
    return np.array(image.GetDirection(), dtype=np.float64).reshape(3, 3)


def voxel_centres(image, start=0, stop=None, out=None):
    """Physical coordinates (k, 3) of the voxel centres of flat indices start..stop-1
    (x fastest, as SimpleITK stores them), so that callers can work in chunks.  `out` is an
    optional (>= k, 3) buffer to fill."""
    origin, m, size = geometry(image)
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
    origin, m, size = geometry(image)
    corners = np.array(np.meshgrid(*[[0, s - 1] for s in size], indexing="ij")).reshape(3, -1).T
    p = origin + corners @ m.T
    return p.min(axis=0), p.max(axis=0)


def overlap(a, b):
    """Whether two boxes intersect; each is an image (the box of its voxel centres) or a
    (lo, hi) pair, e.g. (points.min(0), points.max(0)) of a mesh."""
    import SimpleITK as sitk

    (alo, ahi), (blo, bhi) = [physical_bounds(x) if isinstance(x, sitk.Image)
                              else (np.asarray(x[0], float), np.asarray(x[1], float)) for x in (a, b)]
    return bool(np.all(alo <= bhi) and np.all(blo <= ahi))


def label_array_xyz(image):
    """The voxels of a SimpleITK image as an integer array indexed [x, y, z]."""
    import SimpleITK as sitk

    arr = sitk.GetArrayViewFromImage(image)  # [z, y, x]
    if not np.issubdtype(arr.dtype, np.integer):
        a = np.asarray(arr, dtype=np.float64)
        if not np.all(np.isfinite(a)) or np.any(a != np.round(a)):
            raise InputError("label image: voxel values must be integer labels")
        arr = a.astype(np.int64)
    return np.ascontiguousarray(np.asarray(arr).transpose(2, 1, 0))


def physical_points(image, index):
    """ITK's physical coordinates (mm) of continuous voxel indices (n, 3) in (x, y, z) order."""
    origin = np.array(image.GetOrigin(), dtype=np.float64)
    spacing = np.array(image.GetSpacing(), dtype=np.float64)
    return origin + (index * spacing) @ direction_matrix(image).T


def bounding_box(mask):
    """Inclusive voxel-index bounds (lo, hi) of the True voxels of a 3-D mask."""
    lo, hi = [], []
    for axis in range(3):
        any_ = np.flatnonzero(mask.any(axis=tuple(a for a in range(3) if a != axis)))
        lo.append(any_[0])
        hi.append(any_[-1])
    return np.array(lo, dtype=np.int64), np.array(hi, dtype=np.int64)


def check_image(image, what, scalar=False):
    """Refuse what is not a 3-D SimpleITK image (with scalar=True: of one component per voxel)."""
    import SimpleITK as sitk

    if not isinstance(image, sitk.Image):
        raise InputError(f"{what} must be a SimpleITK image, not {type(image).__name__}")
    if image.GetDimension() != 3:
        raise InputError(f"{what} must be a 3-D image, got {image.GetDimension()}-D")
    if scalar and image.GetNumberOfComponentsPerPixel() != 1:
        raise InputError(f"{what} must be a scalar image, got "
                         f"{image.GetNumberOfComponentsPerPixel()} components per pixel")


def check_same_grid(a, b, what_a, what_b):
    """Voxel-wise comparisons need the same voxels: same size, spacing, origin, direction.

    The tolerances are those of a grid written to and read back from a file (float32 headers),
    relative to the voxel size, not exact equality."""
    sa, sb = np.asarray(a.GetSpacing()), np.asarray(b.GetSpacing())
    problems = []
    if a.GetSize() != b.GetSize():
        problems.append(f"size {a.GetSize()} vs {b.GetSize()}")
    if not np.allclose(sa, sb, rtol=1e-5, atol=0):
        problems.append(f"spacing {tuple(sa)} vs {tuple(sb)}")
    if not np.allclose(a.GetOrigin(), b.GetOrigin(), rtol=0, atol=1e-4 * sa.min()):
        problems.append(f"origin {a.GetOrigin()} vs {b.GetOrigin()}")
    if not np.allclose(a.GetDirection(), b.GetDirection(), rtol=0, atol=1e-5):
        problems.append("direction differs")
    if problems:
        raise InputError(f"{what_a} and {what_b} are not on the same grid: " + "; ".join(problems))
