"""Checks of the inputs that no single file shows wrong: the automatic tissue on a label map
whose 0 is the body, and a moving image that does not cover the moving labels.

Both are measured on the arrays and grids (no meshing) and end in one line naming the files
and the option that settles them.
"""
import numpy as np

from .. import grid
from ..errors import InputError
from ..labels import label_text


def bordering(array, spacing, organs):
    """{label: area (mm²)} of the organs' outer faces, by the label of the voxel across each
    face (a voxel of no organ): which regions surround the organs.  array [z, y, x] (any
    number of axes); spacing (x, y, z) mm (None: 1 mm).  Faces between two organs count for
    neither."""
    inside = np.isin(array, list(organs))
    step = np.ones(array.ndim) if spacing is None else np.asarray(spacing, dtype=np.float64)[::-1]
    areas = {}
    for axis in range(array.ndim):
        area = float(np.prod(np.delete(step, axis)))  # of a face normal to the axis
        lo = tuple(slice(None, -1) if a == axis else slice(None) for a in range(array.ndim))
        hi = tuple(slice(1, None) if a == axis else slice(None) for a in range(array.ndim))
        a, b = inside[lo], inside[hi]
        for across in (array[hi][a & ~b], array[lo][b & ~a]):
            for label, n in zip(*np.unique(across, return_counts=True)):
                areas[int(label)] = areas.get(int(label), 0.0) + float(n) * area
    return areas


def check_automatic_tissue(array, spacing, organs, tissue, counts, where, names=None):
    """Refuse an automatic tissue that looks like an organ because label 0 is the body.

    The automatic rule takes the largest label other than 0 as the tissue: right when 0 is
    the air or the background around a body label, wrong when 0 is the body itself (labels
    0 body, 2 prostate, 3 bladder, 4 rectum): the rectum was then taken as the tissue, its
    region grew over every voxel of label 0 (which is meshed as tissue), its walls were
    loaded anyway, and the run ended on a folded map with a worse fit, without a word.  The
    rule here: with label 0 present and the tissue chosen automatically, label 0 is the body
    when it has more voxels than the chosen tissue and it also covers more of the organs'
    outer faces than the chosen tissue does (bordering): the tissue surrounds the organs,
    and here label 0 does, not the chosen one.  A body label around organs in a scan with
    much air passes (the organs' faces border the body, not the air).

    Refused rather than warned: a run with the wrong tissue is wrong from its first step and
    takes minutes, while one option settles it either way, and the line names both.
    counts: {label: voxels} of the moving labels; where: the moving labels' name.
    """
    if tissue in (None, 0) or counts.get(0, 0) <= counts.get(tissue, 0) or not organs:
        return
    areas = bordering(array, spacing, organs)
    total = sum(areas.values())
    if not total:  # the organs fill the image
        return
    zero, chosen = areas.get(0, 0.0) / total, areas.get(tissue, 0.0) / total
    if zero <= chosen:
        return
    t = label_text(tissue, names or {})
    raise InputError(f"{where}: the automatic tissue would be label {t}, but label 0 is larger "
                     f"({counts[0]} voxels against {counts[tissue]}) and surrounds the organs ({zero:.0%} of "
                     f"their outer faces against {chosen:.0%}): if label 0 is the body, set `tissue_label` 0 "
                     f"(or `tissue_label` {tissue} to keep label {t} as the tissue)")


# Below this share of the moving labels' extent covered by the moving image, the run is refused.
MIN_COVERAGE = 0.5


def coverage(image, labels, samples=32):
    """The share of the moving labels' voxel centres inside the image's voxels (the box ITK's
    interpolators read: continuous index in [-0.5, n - 0.5] along each axis), any grids and
    directions: 1.0 when the labels' eight corner voxels are inside (both boxes are convex),
    else counted on a grid of at most samples**3 points spread over the labels."""
    origin, m, size = grid.geometry(labels)
    o2, m2, size2 = grid.geometry(image)
    to_index = np.linalg.inv(m2)

    def inside(index):
        c = (origin + index @ m.T - o2) @ to_index.T
        return np.all((c >= -0.5 - 1e-6) & (c <= size2 - 0.5 + 1e-6), axis=1)

    corners = np.array(np.meshgrid(*[[0, s - 1] for s in size], indexing="ij")).reshape(3, -1).T
    if inside(corners.astype(np.float64)).all():
        return 1.0
    axes = [np.linspace(0, s - 1, min(int(s), samples)) for s in size]
    return float(inside(np.array(np.meshgrid(*axes, indexing="ij")).reshape(3, -1).T).mean())


def extent(image):
    """'x a..b, y c..d, z e..f mm': the physical box of an image's voxel centres."""
    lo, hi = grid.physical_bounds(image)
    return ", ".join(f"{axis} {a:.4g}..{b:.4g}" for axis, a, b in zip("xyz", lo, hi)) + " mm"


def check_moving_image(image, labels, image_name, labels_name):
    """A warning (or None) for a moving image that covers only part of the moving labels'
    physical extent; an InputError when it covers less than MIN_COVERAGE of it.

    What breaks, measured on a 30 x 30 x 15 case (tests.app.test_inputs.image_case): the
    fit does not use the moving image (Phi is the same to every digit), but warped_image is
    the fill value exactly where the image does not reach: 27%, 50% and 73% fill at 75%, 50%
    and 25% coverage; an image term sees only the covered voxels (a cropped image: Phi 24.3
    at full, 17.2 at half coverage), and an image in the wrong place, the usual cause, wrecks
    it (Phi 24 -> 14786 at 75% coverage, 876 inverted elements at 25%); with no overlap the
    image term is refused for having no voxel.  So: mostly fill (below half) is refused, a
    partial cover is warned of with the share that will be fill."""
    share = coverage(image, labels)
    if share >= 1.0:
        return None
    what = (f"{image_name} covers {share:.0%} of {labels_name} (image {extent(image)}; labels "
            f"{extent(labels)})")
    if share < MIN_COVERAGE:
        raise InputError(f"{what}: the warped image would be mostly fill; is it the image of these labels, "
                         f"in the same frame?")
    return f"{what}: about {1 - share:.0%} of warped_image will be fill, and an image term sees only the rest"
