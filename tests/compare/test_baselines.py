"""taoreg.compare.baselines on a synthetic pair whose true deformation is known.

The moving image is a bright ellipsoid (the "prostate", label 1) and a dark box on a grey
background; the reference image is the same anatomy deformed by a smooth known field, each with
its own Gaussian noise.  Grids of 48x48x24 voxels of 1x1x2 mm.
"""
import numpy as np
import pytest
import SimpleITK as sitk
from scipy.spatial.transform import Rotation

from taoreg.errors import InputError
from taoreg.compare import baselines
from taoreg.imaging import metrics
from tests.helpers.grids import grid, image, voxel_points

ROTATED = Rotation.from_euler("zyx", [25.0, 10.0, -15.0], degrees=True).as_matrix()
CENTER, RADII = np.array([-3.0, 2.0, 0.0]), np.array([12.0, 9.0, 10.0])  # the ellipsoid
BOX_CENTER, BOX_HALF = np.array([12.0, -11.0, 6.0]), np.array([5.0, 5.0, 7.0])
# the true field: a Gaussian bump of 3 mm at the ellipsoid (max |grad D| ~ 0.15: invertible)
BUMP = 3.0 * np.array([1.0, -0.6, 0.4]) / np.linalg.norm([1.0, -0.6, 0.4])
BUMP_SD = 12.0
BACKGROUND = 50.0


def anatomy(x):
    """Intensity at moving-space points: soft-edged (about 1 mm) ellipsoid +50, box -50."""
    r = np.linalg.norm((x - CENTER) / RADII, axis=-1)
    q = np.max(np.abs(x - BOX_CENTER) / BOX_HALF, axis=-1)
    return BACKGROUND + 50 / (1 + np.exp((r - 1) * 12.0)) - 50 / (1 + np.exp((q - 1) * 6.0))


def true_displacement(y):
    return np.exp(-np.sum((y - CENTER) ** 2, -1) / (2 * BUMP_SD ** 2))[..., None] * BUMP


def synthetic_pair(direction=np.eye(3), noise=4.0, seed=0):
    rng = np.random.default_rng(seed)
    ref = grid(direction)
    y = voxel_points(ref)
    d = true_displacement(y)
    # reference(y) = moving(y + D(y)), both evaluated analytically, with independent noise
    fixed = image((anatomy(y + d) + rng.normal(0, noise, y.shape[:3])).astype(np.float32), ref)
    moving = image((anatomy(y) + rng.normal(0, noise, y.shape[:3])).astype(np.float32), ref)

    def inside(x):
        return (np.linalg.norm((x - CENTER) / RADII, axis=-1) < 1).astype(np.uint8)

    # landmarks in the reference at the ellipsoid's and the box's edges, and where they move
    corners = np.array([[-1, 1, 0], [-1, 0, 0], [0, 1, 0], [-1, 1, 1]])
    y_l = np.vstack([CENTER + 0.95 * np.vstack([np.eye(3), -np.eye(3)]) * RADII,
                     BOX_CENTER + corners * BOX_HALF])
    return dict(fixed=fixed, moving=moving, true_field=image(d, ref, vector=True),
                fixed_labels=image(inside(y + d), ref), moving_labels=image(inside(y), ref),
                ref_points=y_l, moving_points=y_l + true_displacement(y_l))


def mean_abs_difference(pair, field):
    tx = sitk.DisplacementFieldTransform(sitk.Image(field))
    warped = sitk.Resample(pair["moving"], pair["fixed"], tx, sitk.sitkLinear, BACKGROUND)
    diff = sitk.GetArrayViewFromImage(warped) - sitk.GetArrayViewFromImage(pair["fixed"])
    return float(np.mean(np.abs(diff)))


def assert_on_reference_grid(field, ref):
    assert field.GetPixelID() == sitk.sitkVectorFloat64
    assert field.GetNumberOfComponentsPerPixel() == 3
    assert field.GetSize() == ref.GetSize()
    assert field.GetSpacing() == ref.GetSpacing()
    assert field.GetOrigin() == ref.GetOrigin()
    assert field.GetDirection() == ref.GetDirection()


@pytest.fixture(scope="module")
def pair():
    return synthetic_pair()


@pytest.fixture(scope="module")
def runs(pair):
    """Each method once, default settings, shared by the tests below."""
    out = {}
    fixed, moving = pair["fixed"], pair["moving"]
    for name, run in [("identity", lambda r: baselines.identity(fixed)),
                      ("demons", lambda r: baselines.demons(fixed, moving, report=r)),
                      ("bspline", lambda r: baselines.bspline(fixed, moving, report=r))]:
        report = {}
        field, seconds = run(report)
        out[name] = dict(field=field, seconds=seconds, report=report)
    return out


def test_identity_is_zero_on_the_reference_grid():
    ref = grid(ROTATED)
    field, seconds = baselines.identity(ref)
    assert_on_reference_grid(field, ref)
    assert not sitk.GetArrayViewFromImage(field).any()
    assert seconds >= 0


@pytest.mark.parametrize("method", ["demons", "bspline"])
def test_baseline_field_is_on_the_reference_grid(runs, pair, method):
    assert_on_reference_grid(runs[method]["field"], pair["fixed"])
    assert runs[method]["seconds"] > 0


@pytest.mark.parametrize("method", ["demons", "bspline"])
def test_baseline_reduces_intensity_and_landmark_errors(runs, pair, method):
    field = runs[method]["field"]
    zero = runs["identity"]["field"]
    # intensities: the noise floor is the difference left by the true field; the method must
    # recover most of the way from the identity's difference to it
    mad_id = mean_abs_difference(pair, zero)
    mad_true = mean_abs_difference(pair, pair["true_field"])
    assert mad_true < mad_id - 0.8  # the deformation is visible above the noise
    assert mean_abs_difference(pair, field) < mad_id - 0.6 * (mad_id - mad_true)
    # landmarks: the identity's errors are the true displacements (1-2.3 mm)
    e_id = metrics.landmark_errors(zero, pair["ref_points"], pair["moving_points"])
    e = metrics.landmark_errors(field, pair["ref_points"], pair["moving_points"])
    true_disp = pair["moving_points"] - pair["ref_points"]
    np.testing.assert_allclose(e_id, np.linalg.norm(true_disp, axis=1))
    assert e.mean() < 0.4 * e_id.mean()
    # the dense error inside the ellipsoid, and no folding
    mask = pair["fixed_labels"]
    assert (metrics.dense_error(field, pair["true_field"], mask)["mean"]
            < 0.5 * metrics.dense_error(zero, pair["true_field"], mask)["mean"])
    assert metrics.jacobian_stats(field)["folded_fraction"] == 0.0


def test_reports_hold_the_settings(runs):
    rep = runs["demons"]["report"]
    assert rep["settings"]["levels"] == (4, 2, 1)
    assert rep["settings"]["variant"] == baselines.DEFAULTS["demons"]["variant"]
    assert [lv["shrink"] for lv in rep["levels"]] == [(4, 4, 2), (2, 2, 1), (1, 1, 1)]
    rep = runs["bspline"]["report"]
    n = max(1, round(48.0 / baselines.DEFAULTS["bspline"]["mesh_size_mm"]))  # a 48 mm image, rounded
    assert rep["settings"]["mesh"] == (n, n, n)
    assert rep["settings"]["sampling_fractions"] == (1.0, 1.0, 1.0)  # small image: all voxels
    assert len(rep["levels"]) == 3 and all(lv["evaluations"] > 0 for lv in rep["levels"])
    assert baselines.settings("bspline", mesh_size_mm=20.0)["mesh_size_mm"] == 20.0
    with pytest.raises(InputError, match="unknown setting"):
        baselines.settings("demons", smothing_sigma=2.0)
    with pytest.raises(InputError, match="unknown setting"):
        baselines.demons(grid(), grid(), smothing_sigma=2.0)


def test_replace_label_makes_the_label_uniform_in_both_images(pair):
    fixed, moving = baselines.prepare_images(pair["fixed"], pair["moving"], pair["fixed_labels"],
                                             pair["moving_labels"], replace_label=1)
    for img, labels, original in [(fixed, pair["fixed_labels"], pair["fixed"]),
                                  (moving, pair["moving_labels"], pair["moving"])]:
        a, m = sitk.GetArrayViewFromImage(img), sitk.GetArrayViewFromImage(labels) == 1
        assert np.ptp(a[m]) == 0.0  # one value inside the label
    # the reference keeps its intensities outside the label and gets the label's mean inside
    a, m = sitk.GetArrayViewFromImage(fixed), sitk.GetArrayViewFromImage(pair["fixed_labels"]) == 1
    o = sitk.GetArrayViewFromImage(pair["fixed"])
    np.testing.assert_array_equal(a[~m], o[~m])
    assert a[m][0] == pytest.approx(o[m].mean(), rel=1e-6)
    with pytest.raises(InputError, match="needs both reference_labels and moving_labels"):
        baselines.demons(pair["fixed"], pair["moving"], moving_labels=pair["moving_labels"],
                         replace_label=1)
    with pytest.raises(InputError, match="label 7 is absent"):
        baselines.prepare_images(pair["fixed"], pair["moving"], pair["fixed_labels"],
                                 pair["moving_labels"], replace_label=7)


def test_demons_with_replaced_label_on_a_rotated_grid():
    """End to end on a rotated grid: the field's vectors are physical, so the landmark errors
    (physical points) still drop; the label replacement leaves the organ's boundary to drive it."""
    p = synthetic_pair(direction=ROTATED, seed=1)
    field, _ = baselines.demons(p["fixed"], p["moving"], moving_labels=p["moving_labels"],
                                reference_labels=p["fixed_labels"], replace_label=1,
                                iterations=(60, 30, 10))
    assert_on_reference_grid(field, p["fixed"])
    zero, _ = baselines.identity(p["fixed"])
    e_id = metrics.landmark_errors(zero, p["ref_points"], p["moving_points"])
    e = metrics.landmark_errors(field, p["ref_points"], p["moving_points"])
    assert e.mean() < 0.5 * e_id.mean()


def test_results_do_not_depend_on_runs_or_threads(pair):
    short = dict(levels=(4, 2))  # coarse levels only: quick, and the reductions are the same
    d1, _ = baselines.demons(pair["fixed"], pair["moving"], iterations=(20, 5), threads=1, **short)
    d1b, _ = baselines.demons(pair["fixed"], pair["moving"], iterations=(20, 5), threads=1, **short)
    d3, _ = baselines.demons(pair["fixed"], pair["moving"], iterations=(20, 5), threads=3, **short)
    b1, _ = baselines.bspline(pair["fixed"], pair["moving"], iterations=8, threads=1, **short)
    b3, _ = baselines.bspline(pair["fixed"], pair["moving"], iterations=8, threads=3, **short)
    arr = sitk.GetArrayViewFromImage
    np.testing.assert_array_equal(arr(d1), arr(d1b))
    np.testing.assert_array_equal(arr(d1), arr(d3))
    np.testing.assert_array_equal(arr(b1), arr(b3))


def test_transform_to_displacement_field_is_the_itk_convention():
    """A B-spline transform with random coefficients on a rotated grid, sampled with
    sitk.TransformToDisplacementField (as bspline() does): D(y) = T(y) - y at each voxel, and
    resampling with the field equals resampling with the transform."""
    ref = grid(ROTATED)
    tx = sitk.BSplineTransformInitializer(ref, [3, 3, 3], 3)
    rng = np.random.default_rng(3)
    tx.SetParameters(tuple(rng.normal(0, 1.5, tx.GetNumberOfParameters())))
    field = sitk.TransformToDisplacementField(tx, sitk.sitkVectorFloat64, ref.GetSize(),
                                              ref.GetOrigin(), ref.GetSpacing(), ref.GetDirection())
    y = voxel_points(ref)
    d = sitk.GetArrayViewFromImage(field)
    sample = [(3, 5, 7), (20, 30, 11), (47, 0, 23), (10, 44, 2)]  # (i, j, k)
    for i, j, k in sample:
        np.testing.assert_allclose(y[k, j, i] + d[k, j, i], tx.TransformPoint(tuple(y[k, j, i])),
                                   atol=1e-10)
    moving = image(anatomy(y).astype(np.float32), ref)
    by_tx = sitk.Resample(moving, ref, tx, sitk.sitkLinear, BACKGROUND)
    by_field = sitk.Resample(moving, ref, sitk.DisplacementFieldTransform(sitk.Image(field)),
                             sitk.sitkLinear, BACKGROUND)
    np.testing.assert_allclose(sitk.GetArrayViewFromImage(by_field),
                               sitk.GetArrayViewFromImage(by_tx), atol=1e-3)
