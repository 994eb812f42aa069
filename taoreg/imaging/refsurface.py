"""Reference organ surfaces from a segmented label image: marching cubes, Taubin smoothing.

Each organ's surface is the 0.5 level set of its binary mask (padded by one voxel, so it is
closed even where the organ touches the image border), in ITK's physical frame (LPS, mm):
physical = origin + direction @ (spacing * index).  Marching cubes on voxels leaves
terraces one voxel high; a few Taubin steps (a shrinking step, then an inflating one)
smooth them without the shrinkage of plain Laplacian smoothing, and a final offset along
the normals gives the surface the volume of the organ's voxels.
"""
import numpy as np
from scipy import sparse

from ..errors import InputError
from ..inverse.surfaces import Surface, make_surface, vertex_adjacency
from ..labels import check_labels
from ..grid import bounding_box, label_array_xyz, physical_points

# Taubin's lambda/mu: the pass-band frequency 1/lambda + 1/mu = 0.1 keeps the organ's shape
# (wavelengths of ~10 edges and longer) and damps the voxel terraces.
TAUBIN_LAMBDA = 0.5
TAUBIN_MU = -0.53


def surfaces_from_labels(label_image, labels, smoothing_iterations=10, keep_volume=True):
    """{label: Surface} of closed, outward-oriented organ surfaces in physical coordinates (mm).

    smoothing_iterations: Taubin steps (each a lambda and a mu pass; 0 for none).
    keep_volume: offset the smoothed surface along its normals so that it encloses the
    volume of the label's voxels (by at most half the smallest voxel spacing).
    """
    import SimpleITK as sitk
    from skimage.measure import marching_cubes

    if not isinstance(label_image, sitk.Image):
        raise InputError(f"surfaces_from_labels: label_image must be a SimpleITK image, "
                         f"not {type(label_image).__name__}")
    if label_image.GetDimension() != 3 or label_image.GetNumberOfComponentsPerPixel() != 1:
        raise InputError("surfaces_from_labels: the label image must be a 3-D scalar image")
    if isinstance(smoothing_iterations, bool) or not isinstance(smoothing_iterations, (int, np.integer)) \
            or smoothing_iterations < 0:
        raise InputError(f"surfaces_from_labels: smoothing_iterations must be a non-negative integer "
                         f"(got {smoothing_iterations!r})")
    organs = check_labels(labels, "surfaces_from_labels")
    arr = label_array_xyz(label_image)
    spacing = np.array(label_image.GetSpacing(), dtype=np.float64)
    out = {}
    for lab in organs:
        mask = arr == lab
        count = int(mask.sum())
        if count == 0:
            raise InputError(f"label image: label {lab} not in the image (no voxel has it)")
        lo, hi = bounding_box(mask)
        sub = np.pad(mask[lo[0]:hi[0] + 1, lo[1]:hi[1] + 1, lo[2]:hi[2] + 1], 1).astype(np.float32)
        verts, tris, _, _ = marching_cubes(sub, level=0.5, spacing=tuple(spacing),
                                           allow_degenerate=False)
        index = verts / spacing - 1.0 + lo  # back from the padded crop to image indices
        surf = make_surface(physical_points(label_image, index), tris, source=f"label {lab}")
        v, t = surf.vertices, surf.triangles
        v = taubin_smooth(v, t, smoothing_iterations)
        if enclosed_volume(v, t) < 0:  # a mirroring direction matrix turns the triangles inside out
            t = t[:, [0, 2, 1]]
        if keep_volume:
            v = _restore_volume(v, t, count * float(np.prod(spacing)), 0.5 * float(spacing.min()))
        out[lab] = Surface(v, t, source=f"label {lab}")
    return out


def enclosed_volume(vertices, triangles):
    """Signed volume enclosed by a closed triangle surface (divergence theorem); > 0 if outward."""
    x = vertices[triangles]
    return float(np.einsum("ij,ij->i", x[:, 0], np.cross(x[:, 1], x[:, 2])).sum() / 6.0)


def taubin_smooth(vertices, triangles, iterations, lam=TAUBIN_LAMBDA, mu=TAUBIN_MU):
    """Taubin lambda/mu smoothing with the umbrella operator (mean of the neighbours minus the vertex)."""
    if iterations == 0:
        return vertices
    a = vertex_adjacency(len(vertices), triangles)
    mean = sparse.diags(1.0 / np.asarray(a.sum(axis=1)).ravel()) @ a
    x = vertices.copy()
    for _ in range(iterations):
        x = x + lam * (mean @ x - x)
        x = x + mu * (mean @ x - x)
    return x


def vertex_normals(vertices, triangles):
    """Unit vertex normals: the sum of the area-weighted normals of the adjacent triangles."""
    x = vertices[triangles]
    fn = 0.5 * np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0])
    n = np.stack([np.bincount(triangles.ravel(), weights=np.repeat(fn[:, k], 3), minlength=len(vertices))
                  for k in range(3)], axis=1)
    return n / np.maximum(np.linalg.norm(n, axis=1), np.finfo(float).tiny)[:, None]


def _restore_volume(vertices, triangles, target, max_offset):
    """Move the surface along its normals by one common offset so that it encloses `target`.

    V(x + d n) = V + d A to first order; three Newton steps are exact to rounding for the
    offsets involved (a fraction of a voxel).  The offset is bounded so that a thin organ,
    whose marching-cubes volume is far below its voxel volume, cannot fold over itself.
    """
    n = vertex_normals(vertices, triangles)
    x = vertices
    total = 0.0
    for _ in range(3):
        area = float(np.linalg.norm(np.cross(x[triangles[:, 1]] - x[triangles[:, 0]],
                                             x[triangles[:, 2]] - x[triangles[:, 0]]), axis=1).sum() / 2)
        step = (target - enclosed_volume(x, triangles)) / area
        total = float(np.clip(total + step, -max_offset, max_offset))
        x = vertices + total * n
    return x
