"""The slices of report.png (taoreg.imaging.slices): in physical space, so that they do not
depend on how an image is stored, and each marker on the side its letter names.

The anatomy is defined in physical space (mm, LPS) and evaluated at the voxel centres of
grids stored in different ways (identity, flipped as NIfTI files often are, axes swapped with
anisotropic spacing), so a slice taken by array index would differ between them.
"""
import numpy as np
import pytest
import SimpleITK as sitk

from taoreg.imaging import slices
from tests.helpers.grids import grid, image, voxel_points

SIZE, SPACING = (30, 28, 20), (1.0, 1.25, 2.0)
FLIPPED = np.diag([-1.0, -1.0, 1.0])
SWAPPED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
# (label, centre (mm), radius (mm)), painted in this order; 7, 8, 9 mark the patient's left,
# anterior and superior sides for the orientation checks
BODY, PROSTATE, BLADDER = 1, 2, 3
BALLS = [(PROSTATE, (0, 0, 0), 5.0), (BLADDER, (0, -8, 10), 5.0),
         (7, (9, 0, 1), 2.5), (8, (0, -9, 1), 2.5), (9, (0, 0, 14), 2.5)]
MARKERS = {7: "L", 8: "A", 9: "S"}
POINT = (0.3, -0.2, 1.2)  # the slices' point: off the voxel boundaries of every grid


def stored(direction=np.eye(3)):
    """The reference grid stored with a direction: the same voxel centres as the identity grid
    (centred at 0), in another index order."""
    R = np.asarray(direction)
    order = np.argmax(np.abs(R), axis=0)  # index axis j runs along physical axis order[j]
    return grid(R, size=tuple(SIZE[a] for a in order), spacing=tuple(SPACING[a] for a in order))


def labels_on(ref, shift=(0.0, 0.0, 0.0)):
    p = voxel_points(ref) - np.asarray(shift)
    out = ((np.abs(p[..., 0]) <= 12) & (np.abs(p[..., 1]) <= 12)).astype(np.uint8) * BODY
    for label, centre, radius in BALLS:
        out[np.linalg.norm(p - centre, axis=-1) <= radius] = label
    return image(out, ref)


def mr_on(ref, shift=(0.0, 0.0, 0.0)):
    """An MR-like image, 0..1000: dark air, tissue around 300, a brighter prostate, and a
    small bright spot at the patient's left."""
    p = voxel_points(ref) - np.asarray(shift)
    lab = sitk.GetArrayFromImage(labels_on(ref, shift))
    out = np.where(lab > 0, 300 + 80 * np.sin(p[..., 0] / 3) * np.cos(p[..., 1] / 4), 0.0)
    out[lab == PROSTATE] = 600
    out[np.linalg.norm(p - (9, 0, 1), axis=-1) <= 1.5] = 1000
    return image(out.astype(np.float32), ref)


@pytest.mark.parametrize("direction", [FLIPPED, SWAPPED], ids=["flipped", "swapped"])
def test_slices_do_not_depend_on_how_the_image_is_stored(direction):
    plain, other = stored(), stored(direction)
    g0, g1 = slices.display_grid(plain), slices.display_grid(other)
    for a, b in ((g0.origin, g1.origin), (g0.spacing, g1.spacing), (g0.size, g1.size)):
        np.testing.assert_allclose(a, b, atol=1e-9)
    np.testing.assert_allclose(g0.spacing, SPACING)  # the reference's spacing, per physical axis
    labels = [labels_on(plain), labels_on(other)]
    assert not np.array_equal(sitk.GetArrayViewFromImage(labels[0])[10],
                              sitk.GetArrayViewFromImage(labels[1])[10])  # the arrays differ
    images = [mr_on(plain), mr_on(other)]
    for plane in slices.PLANES:
        s0, s1 = slices.slice_plane(g0, plane, POINT), slices.slice_plane(g1, plane, POINT)
        assert s0.position == pytest.approx(s1.position) and np.allclose(s0.extent, s1.extent)
        a, b = (slices.sample(x, s, labels=True) for x, s in zip(labels, (s0, s1)))
        assert a.dtype == np.uint8 and np.array_equal(a, b) and {PROSTATE, BODY} <= set(np.unique(a))
        a, b = (slices.sample(x, s) for x, s in zip(images, (s0, s1)))
        np.testing.assert_allclose(a, b, atol=1e-3)


@pytest.mark.parametrize("direction", [np.eye(3), FLIPPED], ids=["identity", "flipped"])
def test_each_marker_lies_on_the_side_its_letter_names(direction):
    """Radiological views: the patient's left on the image's right in axial and coronal panels,
    anterior at the top of the axial and on the left of the sagittal one, superior at the top,
    and the extent puts every pixel at its physical place."""
    ref = stored(direction)
    labels = labels_on(ref)
    g = slices.display_grid(ref)
    seen = set()
    for plane, p in slices.PLANES.items():
        sp = slices.slice_plane(g, plane, POINT)
        assert sp.title.startswith(f"{plane} {'xyz'[p['normal']]} = ")
        pixels = slices.sample(labels, sp, labels=True)
        rows, cols = pixels.shape
        left, right, bottom, top = sp.extent
        for marker, letter in MARKERS.items():
            r, c = np.nonzero(pixels == marker)
            if len(r) == 0:
                continue
            seen.add((plane, letter))
            dr, dc = r.mean() - (rows - 1) / 2, c.mean() - (cols - 1) / 2
            side = (1 if dc > 0 else 0) if abs(dc) > abs(dr) else (3 if dr > 0 else 2)
            assert p["letters"][side] == letter, (plane, marker)
            # pixel centres -> mm through the extent, as imshow(origin="upper") draws them
            h = left + (c.mean() + 0.5) / cols * (right - left)
            v = top + (r.mean() + 0.5) / rows * (bottom - top)
            centre = dict((m, c) for m, c, _ in BALLS)[marker]
            assert abs(h - centre[p["across"]]) < 1.0 and abs(v - centre[p["up"]]) < 1.0, (plane, marker)
    assert seen == {("axial", "L"), ("axial", "A"), ("coronal", "L"), ("coronal", "S"),
                    ("sagittal", "A"), ("sagittal", "S")}
