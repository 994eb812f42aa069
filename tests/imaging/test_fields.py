"""Displacement fields of a mesh deformation in ITK's convention, warping, carried landmarks."""
import numpy as np
import pytest
import SimpleITK as sitk

from taoreg.errors import InputError
from taoreg.imaging.fields import displacement_field, inverse_displacement_field, transport_points, warp
from taoreg.grid import voxel_centres
from taoreg.imaging.io import read_image, write_image
from taoreg.imaging.landmarks import read_landmarks, write_landmarks
from tests.helpers.grids import reference_image, rotation
from tests.helpers.meshes import box_mesh

RNG = np.random.default_rng(20100414)


A = np.array([[0.03, -0.01, 0.02], [0.015, -0.02, 0.01], [-0.01, 0.025, 0.04]])


C = np.array([0.4, -0.3, 0.7])


@pytest.fixture(scope="module")
def affine_case():
    mesh = box_mesh((6, 6, 6), (40.0, 40.0, 40.0), origin=(-20.0, -20.0, -20.0))
    U = mesh.points @ A.T + C
    ref = reference_image()
    field, inside, mask = displacement_field(ref, mesh.points, mesh.tets, U, chunk=97)
    assert sitk.GetArrayViewFromImage(mask).all()
    return mesh, U, ref, field, inside


def preimage(y):
    """x with x + A x + c = y."""
    return np.linalg.solve(np.eye(3) + A, (np.asarray(y) - C).T).T


def test_displacement_field_is_the_affine_preimage(affine_case, tmp_path):
    mesh, U, ref, field, inside = affine_case
    assert inside == 1.0
    assert field.GetPixelID() == sitk.sitkVectorFloat64
    assert field.GetSize() == ref.GetSize()
    for get in ("GetOrigin", "GetSpacing", "GetDirection"):
        assert getattr(field, get)() == getattr(ref, get)()
    path = str(tmp_path / "field.nii.gz")
    write_image(field, path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["field.nii.gz"]
    back = read_image(path, "displacement field")
    assert back.GetPixelID() == sitk.sitkVectorFloat64
    np.testing.assert_allclose(back.GetOrigin(), ref.GetOrigin(), atol=1e-5)
    np.testing.assert_allclose(back.GetDirection(), ref.GetDirection(), atol=1e-6)
    transform = sitk.DisplacementFieldTransform(back)

    y = voxel_centres(ref)
    got = np.array([transform.TransformPoint(p) for p in y])
    np.testing.assert_allclose(got, preimage(y), atol=1e-6)
    # Between voxel centres ITK interpolates the field linearly, exact for an affine field.
    idx = RNG.uniform(0, np.array(ref.GetSize()) - 1, size=(40, 3))
    y = np.array([ref.TransformContinuousIndexToPhysicalPoint(i.tolist()) for i in idx])
    got = np.array([transform.TransformPoint(p) for p in y])
    np.testing.assert_allclose(got, preimage(y), atol=1e-6)


@pytest.mark.parametrize("outside", ["identity", "extend"])
def test_field_outside_the_mesh(outside):
    mesh = box_mesh((2, 2, 2), (4.0, 4.0, 4.0), origin=(-2.0, -2.0, -2.0))
    ref = sitk.Image((10, 10, 10), sitk.sitkUInt8)
    ref.SetOrigin((-4.5, -4.5, -4.5))
    U = 0.1 * np.ones_like(mesh.points) + 0.05 * mesh.points  # not uniform: the fill is seen
    field, inside, mask = displacement_field(ref, mesh.points, mesh.tets, U, outside=outside)
    d = sitk.GetArrayFromImage(field).reshape(-1, 3)
    y = voxel_centres(ref)
    inner = np.all(np.abs(y - 0.1) <= 2.1 - 1e-9, axis=1)  # the deformed box: 1.05 (x + 0.1)
    assert inside == pytest.approx(inner.mean())
    assert np.array_equal(sitk.GetArrayFromImage(mask).reshape(-1).astype(bool), inner)
    np.testing.assert_allclose(d[inner], (y[inner] - 0.1) / 1.05 - y[inner], atol=1e-12)
    if outside == "identity":
        assert np.all(d[~inner] == 0)
    else:  # each outer voxel has the value of its nearest inner voxel: no jump at the edge
        yi, di = y[inner], d[inner]
        for k in np.flatnonzero(~inner)[::7]:
            dist = np.linalg.norm(yi - y[k], axis=1)
            assert np.any(np.all(di[dist <= dist.min() + 1e-9] == d[k], axis=1)), k
    with pytest.raises(InputError, match="outside_mesh must be one of extend, identity"):
        displacement_field(ref, mesh.points, mesh.tets, U, outside="zero")


def test_inverse_field_is_the_fe_map_and_undoes_the_field(affine_case):
    mesh, U, ref, field, _ = affine_case
    moving = reference_image()
    inverse, inside, _ = inverse_displacement_field(moving, mesh.points, mesh.tets, U, chunk=101)
    assert inside == 1.0 and inverse.GetSize() == moving.GetSize()
    x = voxel_centres(moving)
    d = sitk.GetArrayFromImage(inverse).reshape(-1, 3)
    np.testing.assert_allclose(d, x @ A.T + C, atol=1e-9)
    # SimpleITK maps a moving point to the reference with it, and the field maps it back
    forward = sitk.DisplacementFieldTransform(sitk.Image(field))
    backward = sitk.DisplacementFieldTransform(sitk.Image(inverse))
    checked = 0
    for p in x[RNG.choice(len(x), 60, replace=False)]:
        q = backward.TransformPoint(tuple(p))
        index = np.array(ref.TransformPhysicalPointToContinuousIndex(q))
        if np.all(index >= 0) and np.all(index <= np.array(ref.GetSize()) - 1):  # the field is there
            np.testing.assert_allclose(forward.TransformPoint(q), p, atol=1e-6)
            checked += 1
    assert checked >= 10


def test_transport_points_and_landmark_files(affine_case, tmp_path):
    mesh, U, _, _, _ = affine_case
    x = RNG.uniform(-19.5, 19.5, size=(200, 3))
    moved, outside = transport_points(x, mesh.points, mesh.tets, U)
    assert not outside.any()
    np.testing.assert_allclose(moved, x + x @ A.T + C, atol=1e-6)
    far = np.array([[30.0, 0, 0], [0, -25, 0]])
    moved, outside = transport_points(far, mesh.points, mesh.tets, U)
    assert outside.all() and np.array_equal(moved, far)

    path = str(tmp_path / "landmarks.csv")
    names = [f"apex {i}" for i in range(len(x))]
    names[3] = 'base, "left"'
    write_landmarks(path, x, names)
    back, extra = read_landmarks(path)
    assert np.array_equal(back, x)
    assert [r["name"] for r in extra] == names
    write_landmarks(path, x[:2])
    back, extra = read_landmarks(path)
    assert np.array_equal(back, x[:2]) and extra == [{}, {}]
    (tmp_path / "other.csv").write_text("# moving landmarks\nName, Z ,Y,X\n\nu,3,2,1\nv,6,5,4e0\n")
    back, extra = read_landmarks(str(tmp_path / "other.csv"))
    assert back.tolist() == [[1, 2, 3], [4, 5, 6]] and extra == [{"Name": "u"}, {"Name": "v"}]


def moving_grid(pixel=sitk.sitkFloat64):
    image = sitk.Image((26, 24, 20), pixel)
    spacing = np.array([1.5, 1.6, 1.8])
    r = rotation(-0.2, 0.1, 0.25)
    image.SetSpacing(spacing.tolist())
    image.SetDirection(r.ravel().tolist())
    image.SetOrigin((-r @ (spacing * (np.array(image.GetSize()) - 1) / 2)).tolist())
    return image


def test_warp_linear_intensity(affine_case):
    _, _, ref, field, _ = affine_case
    grid = moving_grid()
    g, b = np.array([0.7, -1.3, 2.1]), 5.0
    values = voxel_centres(grid) @ g + b
    nx, ny, nz = grid.GetSize()
    moving = sitk.GetImageFromArray(values.reshape(nz, ny, nx))
    moving.CopyInformation(grid)
    before = sitk.GetArrayFromImage(field)
    out = warp(moving, field, "linear", default=-1000)
    assert np.array_equal(sitk.GetArrayFromImage(field), before)  # the field is untouched
    assert out.GetSize() == ref.GetSize() and out.GetDirection() == ref.GetDirection()
    assert out.GetPixelID() == sitk.sitkFloat64
    y = voxel_centres(ref)
    expected = preimage(y) @ g + b
    np.testing.assert_allclose(sitk.GetArrayFromImage(out).reshape(-1), expected, atol=1e-6)


def test_warp_nearest_keeps_labels(affine_case):
    _, _, ref, field, _ = affine_case
    grid = moving_grid(sitk.sitkUInt8)
    centres = voxel_centres(grid)
    # Labels in slabs along x: 0, 3, 7, 3, ... of 5 mm.
    band = np.floor((centres[:, 0] + 20) / 5).astype(int)
    table = np.array([0, 3, 7, 3, 0, 7, 3, 0, 7])
    nx, ny, nz = grid.GetSize()
    labels = sitk.GetImageFromArray(table[band].astype(np.uint8).reshape(nz, ny, nx))
    labels.CopyInformation(grid)
    out = warp(labels, field, "nearest")
    assert out.GetPixelID() == sitk.sitkUInt8
    got = sitk.GetArrayFromImage(out).reshape(-1)
    assert set(np.unique(got)) <= {0, 3, 7}
    x = preimage(voxel_centres(ref))
    xb = (x[:, 0] + 20) / 5
    # Away from the slab boundaries (more than a voxel diagonal), the label is the slab's.
    clear = np.abs(xb - np.round(xb)) * 5 > 1.5
    assert clear.sum() > 100
    assert np.array_equal(got[clear], table[np.floor(xb[clear]).astype(int)])
    with pytest.raises(InputError, match="unknown interpolator 'cubic'"):
        warp(labels, field, "cubic")
