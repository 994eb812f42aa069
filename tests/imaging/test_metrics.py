"""taoreg.metrics on fields and label maps whose answers are known exactly.

Grids of 48x48x24 voxels of 1x1x2 mm; most tests use a rotated direction, so that a metric that
ignored the direction (or the spacing) would fail.
"""
import numpy as np
import pytest
import SimpleITK as sitk
from scipy import ndimage
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from taoreg.errors import InputError
from taoreg.imaging import metrics
from tests.helpers.grids import SIZE, SPACING, grid, image, voxel_points

ROTATED = Rotation.from_euler("zyx", [30.0, -20.0, 10.0], degrees=True).as_matrix()
# the affine map y -> y + A y + B (A its displacement gradient)
A = np.array([[0.10, 0.05, -0.02], [0.03, -0.08, 0.04], [0.02, 0.01, 0.15]])
B = np.array([1.5, -2.0, 0.5])


def affine_field(ref, a=A, b=B):
    """The ITK field of y -> y + a y + b, exact at every voxel."""
    return image(voxel_points(ref) @ a.T + b, ref, vector=True)


def ball_labels(ref, center, radius, label=1):
    inside = np.linalg.norm(voxel_points(ref) - center, axis=-1) <= radius
    return image((inside * label).astype(np.uint8), ref)


def interior_points(n=25, seed=0):
    """Random points well inside the grid (the grid spans about +-24 mm, +-24 mm, +-24 mm)."""
    return np.random.default_rng(seed).uniform(-15.0, 15.0, size=(n, 3))


@pytest.mark.parametrize("direction", [np.eye(3), ROTATED], ids=["axes", "rotated"])
def test_exact_affine_field_scores_zero(direction):
    ref = grid(direction)
    field = affine_field(ref)
    # the analytic field agrees with ITK's own field of the same affine transform
    tx = sitk.AffineTransform(3)
    tx.SetMatrix(tuple((np.eye(3) + A).ravel()))
    tx.SetTranslation(tuple(B))
    itk_field = sitk.TransformToDisplacementField(tx, sitk.sitkVectorFloat64, ref.GetSize(),
                                                  ref.GetOrigin(), ref.GetSpacing(),
                                                  ref.GetDirection())
    np.testing.assert_allclose(sitk.GetArrayViewFromImage(itk_field),
                               sitk.GetArrayViewFromImage(field), atol=1e-12)
    y = interior_points()
    x = y + y @ A.T + B  # the moving landmarks
    # linear interpolation of an affine field is exact
    np.testing.assert_allclose(metrics.transform_points(field, y), x, atol=1e-10)
    assert metrics.landmark_errors(field, y, x).max() < 1e-10
    mask = ball_labels(ref, np.zeros(3), 15.0)
    err = metrics.dense_error(field, field, mask)
    assert err["mean"] == err["rms"] == err["max"] == 0.0
    assert err["voxels"] == int(sitk.GetArrayViewFromImage(mask).sum())
    assert field.GetSize() == SIZE  # the transform took a copy, not the caller's field


def test_identity_landmark_error_is_the_true_displacement():
    ref = grid(ROTATED)
    zero = sitk.Image(SIZE, sitk.sitkVectorFloat64, 3)
    zero.CopyInformation(ref)
    y = interior_points()
    true_disp = y @ A.T + B
    np.testing.assert_allclose(metrics.landmark_errors(zero, y, y + true_disp),
                               np.linalg.norm(true_disp, axis=1), rtol=1e-12)
    # dense error of the zero field against the truth: |D_true| over the mask
    mask = ball_labels(ref, np.zeros(3), 12.0)
    m = sitk.GetArrayViewFromImage(mask) != 0
    d = np.linalg.norm(voxel_points(ref)[m] @ A.T + B, axis=1)
    err = metrics.dense_error(zero, affine_field(ref), mask)
    assert err["mean"] == pytest.approx(d.mean(), rel=1e-12)
    assert err["rms"] == pytest.approx(np.sqrt(np.mean(d * d)), rel=1e-12)
    assert err["max"] == pytest.approx(d.max(), rel=1e-12)


def test_bad_inputs_raise_clear_errors():
    ref = grid(ROTATED)
    field = affine_field(ref)
    with pytest.raises(InputError, match="outside the displacement field's grid"):
        metrics.transform_points(field, [[0.0, 0.0, 0.0], [200.0, 0.0, 0.0]])
    with pytest.raises(InputError, match=r"shape \(k, 3\)"):
        metrics.transform_points(field, [1.0, 2.0, 3.0])
    with pytest.raises(InputError, match="sitkVectorFloat64"):
        metrics.transform_points(sitk.Cast(field, sitk.sitkVectorFloat32), [[0.0, 0.0, 0.0]])
    with pytest.raises(InputError, match="pair up"):
        metrics.landmark_errors(field, np.zeros((3, 3)), np.zeros((2, 3)))
    other = grid(np.eye(3))
    with pytest.raises(InputError, match="not on the same grid"):
        metrics.dense_error(field, affine_field(other), ball_labels(ref, np.zeros(3), 5.0))
    with pytest.raises(InputError, match="mask is empty"):
        metrics.dense_error(field, field, ball_labels(ref, np.zeros(3), 5.0, label=0))


def test_dice():
    ref = grid(ROTATED)
    a = ball_labels(ref, np.zeros(3), 10.0, label=2)
    assert metrics.dice(a, a, 2) == 1.0
    far = ball_labels(ref, np.array([17.0, 0.0, 0.0]), 5.0, label=2)  # 2 mm gap between the balls
    assert metrics.dice(a, far, 2) == 0.0
    # by voxel counts: |A & B| = |B| when B is inside A
    small = ball_labels(ref, np.zeros(3), 6.0, label=2)
    na, ns = (int((sitk.GetArrayViewFromImage(x) == 2).sum()) for x in (a, small))
    assert metrics.dice(a, small, 2) == pytest.approx(2 * ns / (na + ns))
    with pytest.raises(InputError, match="in neither image"):
        metrics.dice(a, a, 7)
    with pytest.raises(InputError, match="integer label image"):
        metrics.dice(sitk.Cast(a, sitk.sitkFloat32), a, 2)


def _brute_force_surface_distances(a, b, label):
    """Contour voxel centres by erosion (face connectivity), nearest distances with a k-d tree in
    physical coordinates: an independent check of LabelContour + SignedMaurerDistanceMap."""
    pts = voxel_points(a)
    surfaces = []
    for img in (a, b):
        m = sitk.GetArrayViewFromImage(img) == label
        border = m & ~ndimage.binary_erosion(m, ndimage.generate_binary_structure(3, 1),
                                             border_value=0)
        surfaces.append(pts[border])
    d_ab = cKDTree(surfaces[1]).query(surfaces[0])[0]
    d_ba = cKDTree(surfaces[0]).query(surfaces[1])[0]
    return np.concatenate([d_ab, d_ba])


@pytest.mark.parametrize("direction", [np.eye(3), ROTATED], ids=["axes", "rotated"])
def test_surface_distances_of_a_shifted_ball(direction):
    ref = grid(direction)
    shift = 2.0 * direction[:, 0]  # 2 mm along the grid's first axis: exactly 2 voxels
    a = ball_labels(ref, np.zeros(3), 10.0)
    b = ball_labels(ref, shift, 10.0)
    s = metrics.surface_distances(a, b, 1)
    d = _brute_force_surface_distances(a, b, 1)
    assert s["mean"] == pytest.approx(d.mean(), abs=1e-5)
    assert s["rms"] == pytest.approx(np.sqrt(np.mean(d * d)), abs=1e-5)
    assert s["p95"] == pytest.approx(np.percentile(d, 95), abs=1e-5)
    # B's voxels are A's moved by 2 voxels, so no surface point is farther than 2 mm from the
    # other surface, and the poles along the shift are exactly 2 mm away
    assert s["max"] == pytest.approx(2.0, abs=1e-5)
    # the continuous spheres: distance |sqrt(R^2 - 2 R d u + d^2) - R| ~ d |u|, u = cos(angle to
    # x) uniform on the sphere: mean 1 mm, rms 1.155 mm; the voxel staircase lowers the mean a
    # little (where the surface is oblique, parts of the two contours coincide)
    assert s["mean"] == pytest.approx(1.0, abs=0.2)
    assert s["rms"] == pytest.approx(1.155, abs=0.1)
    assert metrics.surface_distances(a, a, 1)["max"] == 0.0
    with pytest.raises(InputError, match="absent from b_labels"):
        metrics.surface_distances(a, ball_labels(ref, np.zeros(3), 10.0, label=3), 1)


def test_warp_labels_by_a_translation_of_two_voxels():
    ref = grid(ROTATED)
    labels = ball_labels(ref, np.array([3.0, -2.0, 1.0]), 9.0, label=4)
    # D = 2 voxels along the grid's first axis, as a physical vector
    shift = 2.0 * SPACING[0] * ROTATED[:, 0]
    field = image(np.broadcast_to(shift, SIZE[::-1] + (3,)).copy(), ref, vector=True)
    warped = metrics.warp_labels(labels, field)
    assert warped.GetPixelID() == labels.GetPixelID()
    w, L = sitk.GetArrayViewFromImage(warped), sitk.GetArrayViewFromImage(labels)
    # L_ref(i) = L_moving(i + 2) along x; the last two columns come from outside: 0
    np.testing.assert_array_equal(w[:, :, :-2], L[:, :, 2:])
    assert not w[:, :, -2:].any()


def test_jacobian_of_an_affine_field_is_exact_everywhere():
    ref = grid(ROTATED)
    field = affine_field(ref)
    det_image = metrics.jacobian_determinant(field)  # keep it: a view does not own the pixels
    det = sitk.GetArrayViewFromImage(det_image)
    # everywhere, borders included (the linear extrapolation makes them exact too)
    np.testing.assert_allclose(det, np.linalg.det(np.eye(3) + A), rtol=1e-10)
    st = metrics.jacobian_stats(field, mask=ball_labels(ref, np.zeros(3), 8.0))
    assert st["min_det"] == pytest.approx(np.linalg.det(np.eye(3) + A), rel=1e-10)
    assert st["folded_fraction"] == 0.0


def test_a_folding_field_is_detected():
    ref = grid(ROTATED)
    y = voxel_points(ref)
    # D_x = -2.5 x w(y), w a Gaussian of sd 6 mm: at the centre dD_x/dx = -2.5, det = -1.5 < 0;
    # far away the field vanishes and det -> 1
    w = np.exp(-np.sum(y * y, -1) / (2 * 6.0 ** 2))
    d = np.zeros(y.shape)
    d[..., 0] = -2.5 * y[..., 0] * w
    st = metrics.jacobian_stats(image(d, ref, vector=True))
    # the voxels nearest the centre are 0.5-1 mm off it: a little above -1.5
    assert -1.6 < st["min_det"] < -1.2
    assert 0.0 < st["folded_fraction"] < 0.2
    # the analytic det: 1 + dD_x/dx = 1 - 2.5 w (1 - x^2 / 36); folded where it is <= 0
    analytic = 1 - 2.5 * w * (1 - y[..., 0] ** 2 / 36.0)
    assert st["folded_fraction"] == pytest.approx(np.mean(analytic <= 0), abs=0.01)
