"""report.png, the QA sheet: the intensity window, the inverted elements, the numbers, and
the whole sheet on a small synthetic registration (the anatomy of test_slices, in physical
space, on a grid stored flipped as NIfTI files often are)."""
from types import SimpleNamespace

import matplotlib.image
import numpy as np
import pytest

from taoreg.imaging import report, slices
from tests.helpers.grids import image, voxel_points
from tests.imaging.test_slices import BLADDER, FLIPPED, POINT, PROSTATE, labels_on, mr_on, stored


def test_the_window_adapts_to_an_mr_image():
    ref = stored(FLIPPED)
    g = slices.display_grid(ref)
    planes = [slices.slice_plane(g, plane, POINT) for plane in slices.PLANES]
    mr, labels = mr_on(ref), labels_on(ref)
    pixels = [slices.sample(mr, sp) for sp in planes]
    lo, hi = report.body_window(pixels, [slices.sample(labels, sp, labels=True) for sp in planes])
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
    g = slices.display_grid(stored())
    h, v = slices.slice_plane(g, "axial", (0, 0, 0)).project(found)  # within a slice (2 mm)
    np.testing.assert_allclose(np.c_[h, v], found[:, :2])
    assert len(slices.slice_plane(g, "axial", (0, 0, 10)).project(found)[0]) == 0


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
