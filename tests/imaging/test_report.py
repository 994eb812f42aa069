"""report.png, the QA sheet: slices in physical space, the intensity window, the inverted
elements, the numbers, and the whole sheet on a small synthetic registration.

The anatomy is defined in physical space (mm, LPS) and evaluated at the voxel centres of
grids stored in different ways (identity, flipped as NIfTI files often are, axes swapped with
anisotropic spacing), so a slice taken by array index would differ between them.
"""
from types import SimpleNamespace

import matplotlib.image
import numpy as np
import pytest
import SimpleITK as sitk

from taoreg.imaging import report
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


# --- slices in physical space ---------------------------------------------------------------

@pytest.mark.parametrize("direction", [FLIPPED, SWAPPED], ids=["flipped", "swapped"])
def test_slices_do_not_depend_on_how_the_image_is_stored(direction):
    plain, other = stored(), stored(direction)
    g0, g1 = report.display_grid(plain), report.display_grid(other)
    for a, b in ((g0.origin, g1.origin), (g0.spacing, g1.spacing), (g0.size, g1.size)):
        np.testing.assert_allclose(a, b, atol=1e-9)
    np.testing.assert_allclose(g0.spacing, SPACING)  # the reference's spacing, per physical axis
    labels = [labels_on(plain), labels_on(other)]
    assert not np.array_equal(sitk.GetArrayViewFromImage(labels[0])[10],
                              sitk.GetArrayViewFromImage(labels[1])[10])  # the arrays differ
    images = [mr_on(plain), mr_on(other)]
    for plane in report.PLANES:
        s0, s1 = report.slice_plane(g0, plane, POINT), report.slice_plane(g1, plane, POINT)
        assert s0.position == pytest.approx(s1.position) and np.allclose(s0.extent, s1.extent)
        a, b = (report.sample(x, s, labels=True) for x, s in zip(labels, (s0, s1)))
        assert a.dtype == np.uint8 and np.array_equal(a, b) and {PROSTATE, BODY} <= set(np.unique(a))
        a, b = (report.sample(x, s) for x, s in zip(images, (s0, s1)))
        np.testing.assert_allclose(a, b, atol=1e-3)


@pytest.mark.parametrize("direction", [np.eye(3), FLIPPED], ids=["identity", "flipped"])
def test_each_marker_lies_on_the_side_its_letter_names(direction):
    """Radiological views: the patient's left on the image's right in axial and coronal panels,
    anterior at the top of the axial and on the left of the sagittal one, superior at the top,
    and the extent puts every pixel at its physical place."""
    ref = stored(direction)
    labels = labels_on(ref)
    g = report.display_grid(ref)
    seen = set()
    for plane, p in report.PLANES.items():
        sp = report.slice_plane(g, plane, POINT)
        assert sp.title.startswith(f"{plane} {'xyz'[p['normal']]} = ")
        pixels = report.sample(labels, sp, labels=True)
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


def test_the_window_adapts_to_an_mr_image():
    ref = stored(FLIPPED)
    g = report.display_grid(ref)
    planes = [report.slice_plane(g, plane, POINT) for plane in report.PLANES]
    mr, labels = mr_on(ref), labels_on(ref)
    pixels = [report.sample(mr, sp) for sp in planes]
    lo, hi = report.body_window(pixels, [report.sample(labels, sp, labels=True) for sp in planes])
    assert 150 < lo < 300 and 600 <= hi <= 1000  # inside 0..1000, far from -200..250 HU
    assert report.intensity_window(np.concatenate([p.ravel() for p in pixels]))[0] == 0  # the air's
    assert report.intensity_window([5.0, 5.0]) == (4.5, 5.5)  # a flat image still has a window


# --- inverted elements and the numbers --------------------------------------------------------

def small_mesh():
    """Three tetrahedra (positively oriented), the second inverted by the displacement: its
    apex pushed through its base."""
    unit = np.array([[0, 0, 0], [3, 0, 0], [0, 3, 0], [0, 0, 3]], dtype=float)
    points = np.concatenate([unit + (-8, -8, 0), unit + (-1, -1, 0), unit + (5, 5, -2)])
    tets = np.arange(12).reshape(3, 4)
    displacement = np.full((12, 3), 0.2)
    displacement[7] = (0, 0, -6)
    return SimpleNamespace(points=points, tets=tets), displacement


def test_the_inverted_element_is_found_and_marked_near_its_slice():
    mesh, u = small_mesh()
    found = report.inverted_element_centroids(mesh.points, mesh.tets, u)
    np.testing.assert_allclose(found, [(mesh.points[4:8] + u[4:8]).mean(axis=0)])  # (-0.05, -0.05, -0.6)
    assert report.inverted_element_centroids(mesh.points, mesh.tets, np.zeros_like(u)).shape == (0, 3)
    g = report.display_grid(stored())
    h, v = report.slice_plane(g, "axial", (0, 0, 0)).project(found)  # within a slice (2 mm)
    np.testing.assert_allclose(np.c_[h, v], found[:, :2])
    assert len(report.slice_plane(g, "axial", (0, 0, 10)).project(found)[0]) == 0


def numbers_reg(E_sd):
    return SimpleNamespace(organs=(2, 3), estimated=(2, 3, 4), E={1: 10.0, 2: 30.0, 3: 5.0, 4: 8.0}, E_sd=E_sd,
                           summary=dict(organs={"2": dict(dice_before=0.81, dice_after=0.95, surface_mean_mm_before=2.0,
                                                          surface_mean_mm_after=0.4)},
                                        map=dict(min_jacobian=-0.2, inverted_elements=1), landmarks_outside_mesh=2))


def test_the_numbers_say_which_moduli_are_not_identifiable():
    names = {2: "prostate", 3: "bladder", 4: "rectum"}
    # E 30 ± 3: determined; E 5 ± 7 (coefficient of variation > 1), a NaN and a missing sd: not
    for E_sd in ({2: 3.0, 3: 7.0, 4: float("nan")}, {2: 3.0, 3: 7.0}):
        lines = [t for t, _ in report.summary_lines(numbers_reg(E_sd), names)]
        dice, E = [t.split() for t in lines if t.startswith("prostate")]
        assert dice[1:] == ["0.810", "->", "0.950", "2.00", "->", "0.40"]
        assert E[1:] == ["30", "±", "3"]
        for organ in ("bladder", "rectum"):
            assert [t for t in lines if t.startswith(organ)][0].endswith("not identifiable"), (organ, E_sd)
    text = "\n".join(lines)
    assert "1 inverted element\n" in text and "landmarks outside the mesh: 2" in text
    assert "E (kPa), given: 1 10" in text  # label 1, which has no name
    none = "\n".join(t for t, _ in report.summary_lines(numbers_reg(None), names))
    assert "not identifiable" not in none and "no standard deviation computed" in none
    odd = report.summary_lines(numbers_reg(None), {2: "$x$"})
    assert any(t.startswith(r"\$x\$") for t, _ in odd) and not any("$x$" in t for t, _ in odd)


# --- the sheet --------------------------------------------------------------------------------

def registration(with_image, names):
    """A small registration, its reference grid flipped as NIfTI files often are: the moving
    anatomy 2 mm to the patient's right of the reference, the warped one on it."""
    ref = stored(FLIPPED)
    reference = labels_on(ref)
    moving = labels_on(ref, shift=(-2.0, 0.0, 0.0))
    field = image(np.broadcast_to((-2.0, 0.0, 0.0), (*ref.GetSize()[::-1], 3)) * 1.0
                  + 0.02 * voxel_points(ref), ref, vector=True)
    mesh, u = small_mesh()
    history = [dict(objective=100.0 / (k + 1), rms_mm=2.0 / (k + 1), E={1: 10.0, 2: 10.0 + k, 3: 10.0 - k})
               for k in range(6)]
    return SimpleNamespace(
        moving_image=mr_on(ref, shift=(-2.0, 0.0, 0.0)) if with_image else None, moving_labels=moving,
        moving_on_reference=moving, warped_image=mr_on(ref) if with_image else None, warped_labels=reference,
        reference_labels=reference, field=field, organs=(PROSTATE, BLADDER), label_names=names,
        history=history if with_image else [], E={1: 10.0, 2: 15.0, 3: 5.0}, estimated=(2, 3),
        E_sd={2: 1.5, 3: float("inf")} if with_image else None,
        summary=dict(organs={str(o): dict(dice_before=0.7, dice_after=0.95, surface_mean_mm_before=2.0,
                                          surface_mean_mm_after=0.3) for o in (PROSTATE, BLADDER)},
                     map=dict(min_jacobian=-0.5, inverted_elements=1), landmarks_outside_mesh=0),
        mesh=mesh, displacement=u)


@pytest.mark.parametrize("with_image, names", [(True, {2: "prostate", 3: "bladder (a$b)"}),
                                                (False, {2: "$x$", 3: "$\\bad{$"})],
                         ids=["image-sd-history", "labels-only-odd-names"])
def test_the_sheet_is_written(tmp_path, with_image, names):
    path = tmp_path / "report.png"
    report.write_qa_report(str(path), registration(with_image, names))
    png = matplotlib.image.imread(str(path))
    assert png.shape == (report.FIGSIZE[1] * report.DPI, report.FIGSIZE[0] * report.DPI, 4)
    rgb = png[..., :3].reshape(-1, 3)
    colours = np.unique(np.round(rgb * 255).astype(np.int64) @ (1, 256, 65536))
    assert rgb.std() > 0.1 and len(colours) > 200  # grey and coloured panels, not blank
    assert (np.abs(rgb - (1, 0, 0)).max(axis=1) < 0.1).sum() > 50  # the reference contours, in red


def test_a_report_that_fails_costs_only_the_report(tmp_path, capsys):
    """Whatever the plotting stack raises, report.png is not left half-written, the reason
    goes into the summary and one WARNING line is printed."""
    from taoreg.imaging.result import ImageRegistration

    path = tmp_path / "report.png"

    def broken(p):
        open(p, "wb").write(b"half a png")
        raise ValueError("no font for this label\nsecond line")

    fake = SimpleNamespace(summary={}, _write_report=broken)
    ImageRegistration._report_or_say_why(fake, str(path))
    assert not path.exists()
    assert fake.summary["report"] == "not written: no font for this label"
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "WARNING: report.png not written (no font for this label)" in err


def test_with_label_0_as_the_tissue_the_window_spans_it():
    """A lung mask (1 the lung, 0 the rest, the tissue): the window is not the lung's alone."""
    lung = np.full((50, 50), -850.0)
    rest = np.full((50, 50), 40.0)
    pixels = [np.concatenate([lung, rest])]
    labels = [np.concatenate([np.ones_like(lung), np.zeros_like(rest)])]
    lo, hi = report.body_window(pixels, labels)
    assert hi < -800  # label 0 as background: the lung only
    lo, hi = report.body_window(pixels, labels, background=None)
    assert lo <= -850 and hi >= 40
