"""Checks of the inputs that no single file shows wrong: the automatic tissue on a label map
whose 0 is the body.

Measured on the label array (no meshing); a refusal is one line naming the file and the
option that settles it.
"""
import numpy as np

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

