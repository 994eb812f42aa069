"""Point location, displacement fields in ITK's convention, warping, landmarks, image input."""
import gzip
import struct

import numpy as np
import pytest
import SimpleITK as sitk
from meshes import box_mesh
from scipy.spatial import Delaunay

from taoreg.errors import InputError
from taoreg.images import (check_geometry, displacement_field, overlap, physical_bounds,
                           read_image, read_labels, read_landmarks, transport_points, voxel_centres,
                           warp, write_image, write_landmarks)
from taoreg.locate import TetLocator, _affine_maps

RNG = np.random.default_rng(20100414)


def brute_force(points, tets, q):
    """Barycentric coordinates of every query in every tetrahedron, (q, m, 4)."""
    x = points[tets]
    e = x[:, 1:] - x[:, :1]
    lam = np.einsum("qmj,mjk->qmk", q[:, None, :] - x[None, :, 0], np.linalg.inv(e))
    return np.concatenate([1 - lam.sum(axis=2, keepdims=True), lam], axis=2)


def check_located(points, tets, q, cell, bary, tol=1e-10):
    """Each found point is reproduced by its barycentric coordinates in its tetrahedron, and
    that tetrahedron holds it at least as deeply as any other (brute force)."""
    loc = TetLocator(points, tets)
    assert np.all(cell >= 0)
    assert np.allclose(bary.sum(axis=1), 1.0, atol=1e-12)
    assert bary.min() >= -tol
    np.testing.assert_allclose(loc.interpolate(points, cell, bary), q, atol=1e-12)
    np.testing.assert_allclose(np.einsum("qa,qak->qk", bary, points[tets[cell]]), q, atol=1e-12)
    best = brute_force(points, tets, q).min(axis=2).max(axis=1)
    np.testing.assert_allclose(bary.min(axis=1), best, atol=1e-12)


def test_locate_random_points_in_box():
    mesh = box_mesh((5, 4, 3), (2.0, 3.0, 1.5), origin=(-1.0, 0.5, 2.0))
    loc = TetLocator(mesh.points, mesh.tets)
    q = RNG.uniform((-1, 0.5, 2), (1, 3.5, 3.5), size=(3000, 3))
    cell, bary = loc.locate(q)
    check_located(mesh.points, mesh.tets, q, cell, bary)
    outside = np.array([[-1.01, 1, 2.5], [0, 3.6, 2.5], [0, 1, 1.99], [5, 5, 5], [np.nan, 1, 2.5],
                        [-1 - 1e-6, 0.5, 2.0]])
    cell, bary = loc.locate(outside)
    assert np.all(cell == -1) and np.all(bary == 0)


def test_locate_nodes_edges_and_shared_faces():
    mesh = box_mesh((3, 3, 3), (3.0, 3.0, 3.0))
    p, t = mesh.points, mesh.tets
    faces = p[t[:, [[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]]]].mean(axis=2).reshape(-1, 3)
    edges = 0.5 * (p[t[:, [0, 0, 0, 1, 1, 2]]] + p[t[:, [1, 2, 3, 2, 3, 3]]]).reshape(-1, 3)
    for q in (p, faces, edges):
        cell, bary = TetLocator(p, t).locate(q)
        check_located(p, t, q, cell, bary)
    # On a node every tetrahedron around it qualifies equally (min coordinate 0): the lowest index wins.
    cell, _ = TetLocator(p, t).locate(p)
    lowest = np.full(len(p), len(t))
    np.minimum.at(lowest, t.ravel(), np.repeat(np.arange(len(t)), 4))
    assert np.array_equal(cell, lowest)


def test_locate_unstructured_mesh_and_interpolation():
    pts = RNG.uniform(-5, 5, size=(200, 3))
    tets = Delaunay(pts).simplices
    vol = np.einsum("ij,ij->i", pts[tets[:, 1]] - pts[tets[:, 0]],
                    np.cross(pts[tets[:, 2]] - pts[tets[:, 0]], pts[tets[:, 3]] - pts[tets[:, 0]]))
    tets = tets[np.abs(vol) > 1e-9]
    loc = TetLocator(pts, tets)
    q = RNG.uniform(-6, 6, size=(1500, 3))
    cell, bary = loc.locate(q)
    lam = brute_force(pts, tets, q).min(axis=2)
    inside = lam.max(axis=1) >= -1e-10
    assert np.array_equal(cell >= 0, inside)
    check_located(pts, tets, q[inside], cell[inside], bary[inside])
    # A linear field is interpolated exactly; outside rows get the fill value.
    f = pts @ np.array([[1.0, -2.0], [0.5, 0.0], [3.0, 1.0]]) + [1.0, 2.0]
    v = loc.interpolate(f, cell, bary, fill=-7.0)
    np.testing.assert_allclose(v[inside], q[inside] @ np.array([[1.0, -2.0], [0.5, 0.0], [3.0, 1.0]])
                               + [1.0, 2.0], atol=1e-10)
    assert np.all(v[~inside] == -7.0)
    assert loc.interpolate(f[:, 0], cell, bary).shape == (len(q),)


def test_affine_maps_skip_degenerate_tetrahedra():
    pts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0]], dtype=float)
    tets = np.array([[0, 1, 2, 3], [0, 1, 2, 4]])  # the second is flat
    assert np.all(np.isnan(_affine_maps(pts, tets)[:, 1]))
    cell, _ = TetLocator(pts, tets).locate([[0.1, 0.1, 0.1], [0.5, 0.5, 0.0], [0.6, 0.6, 0.0]])
    assert cell.tolist() == [0, 0, -1]


# --- displacement fields of an affine deformation ------------------------------------------

A = np.array([[0.03, -0.01, 0.02], [0.015, -0.02, 0.01], [-0.01, 0.025, 0.04]])
C = np.array([0.4, -0.3, 0.7])


def rotation(ax, ay, az):
    cx, sx, cy, sy, cz, sz = np.cos(ax), np.sin(ax), np.cos(ay), np.sin(ay), np.cos(az), np.sin(az)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rz @ ry @ rx


def reference_image(size=(12, 10, 6), spacing=(1.0, 1.0, 3.0), angles=(0.3, -0.5, 0.8)):
    """A small reference grid, rotated and anisotropic, centred near (1, -1, 2) mm."""
    image = sitk.Image(size, sitk.sitkFloat32)
    r = rotation(*angles)
    image.SetSpacing(spacing)
    image.SetDirection(r.ravel().tolist())
    half = r @ (np.array(spacing) * (np.array(size) - 1) / 2)
    image.SetOrigin((np.array([1.0, -1.0, 2.0]) - half).tolist())
    return image


@pytest.fixture(scope="module")
def affine_case():
    mesh = box_mesh((6, 6, 6), (40.0, 40.0, 40.0), origin=(-20.0, -20.0, -20.0))
    U = mesh.points @ A.T + C
    ref = reference_image()
    field, inside = displacement_field(ref, mesh.points, mesh.tets, U, chunk=97)
    return mesh, U, ref, field, inside


def preimage(y):
    """x with x + A x + c = y."""
    return np.linalg.solve(np.eye(3) + A, (np.asarray(y) - C).T).T


def test_voxel_centres_and_bounds_follow_itk():
    ref = reference_image()
    n = int(np.prod(ref.GetSize()))
    y = voxel_centres(ref)
    nx, ny, _ = ref.GetSize()
    itk = [ref.TransformIndexToPhysicalPoint((f % nx, (f // nx) % ny, f // (nx * ny)))
           for f in range(n)]
    np.testing.assert_allclose(y, itk, atol=1e-12)
    np.testing.assert_array_equal(voxel_centres(ref, 100, 250), y[100:250])
    lo, hi = physical_bounds(ref)
    np.testing.assert_allclose(lo, y.min(axis=0), atol=1e-12)
    np.testing.assert_allclose(hi, y.max(axis=0), atol=1e-12)
    assert overlap(ref, (lo - 1, lo))  # touching at a corner
    assert overlap(ref, ref)
    assert overlap(ref, (np.array([-20.0] * 3), np.array([20.0] * 3)))
    assert not overlap(ref, (hi + 0.1, hi + 5))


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


def test_field_outside_the_mesh_is_identity():
    mesh = box_mesh((2, 2, 2), (4.0, 4.0, 4.0), origin=(-2.0, -2.0, -2.0))
    ref = sitk.Image((10, 10, 10), sitk.sitkUInt8)
    ref.SetOrigin((-4.5, -4.5, -4.5))
    field, inside = displacement_field(ref, mesh.points, mesh.tets, 0.1 * np.ones_like(mesh.points))
    d = sitk.GetArrayFromImage(field).reshape(-1, 3)
    y = voxel_centres(ref)
    inner = np.all(np.abs(y - 0.1) <= 2, axis=1)
    assert inside == pytest.approx(inner.mean())
    np.testing.assert_allclose(d[inner], -0.1, atol=1e-12)
    assert np.all(d[~inner] == 0)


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


# --- warping -----------------------------------------------------------------------------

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


# --- image files -------------------------------------------------------------------------

def write_mha(path, **fields):
    header = dict(ObjectType="Image", NDims="3", DimSize="2 2 2", ElementType="MET_UCHAR",
                  ElementSpacing="1 1 1", Offset="0 0 0", TransformMatrix="1 0 0 0 1 0 0 0 1",
                  ElementDataFile="LOCAL")
    header.update(fields)
    with open(path, "wb") as fh:
        fh.write("".join(f"{k} = {v}\n" for k, v in header.items()).encode())
        fh.write(bytes(8))
    return str(path)


def test_read_image_bad_inputs(tmp_path):
    ok = sitk.Image((4, 4, 4), sitk.sitkInt16)
    ok.SetSpacing((0.5, 0.5, 2.0))
    write_image(ok, str(tmp_path / "ok.nii.gz"))
    image = read_image(str(tmp_path / "ok.nii.gz"), "reference")
    assert image.GetSize() == (4, 4, 4) and image.GetSpacing() == (0.5, 0.5, 2.0)

    cases = []
    cases.append((str(tmp_path / "missing.nii.gz"),
                  "moving labels image .*missing.nii.gz does not exist"))
    (tmp_path / "garbage.nii.gz").write_bytes(RNG.integers(0, 256, 400, dtype=np.uint8).tobytes())
    cases.append((str(tmp_path / "garbage.nii.gz"), "cannot read moving labels image .*garbage.nii.gz: "
                  "not an image file"))
    sitk.WriteImage(sitk.Image((5, 5), sitk.sitkUInt8), str(tmp_path / "flat.nii.gz"))
    cases.append((str(tmp_path / "flat.nii.gz"), "flat.nii.gz is 2-D; a 3-D image is needed"))
    # MetaImage headers are text; ITK reads "nan" as 0 and refuses a zero spacing.
    for name, spacing in (("nan.mha", "nan 1 1"), ("zero.mha", "1 0 1")):
        cases.append((write_mha(tmp_path / name, ElementSpacing=spacing),
                      f"{name}: the voxel spacing is zero or not a number"))
    cases.append((write_mha(tmp_path / "singular.mha", TransformMatrix="1 0 0 1 0 0 0 0 1"),
                  "singular.mha: the direction matrix is singular"))
    nan_origin = sitk.Image((3, 3, 3), sitk.sitkUInt8)
    nan_origin.SetOrigin((float("nan"), 0.0, 0.0))
    sitk.WriteImage(nan_origin, str(tmp_path / "origin.nii"))
    cases.append((str(tmp_path / "origin.nii"),
                  r"origin.nii: the origin \(nan, 0.0, 0.0\) is not finite"))
    # NIfTI's sform is binary: put a NaN in its first row.
    raw = bytearray((tmp_path / "ok.nii.gz").read_bytes())
    raw = bytearray(gzip.decompress(bytes(raw)))
    raw[280:284] = struct.pack("<f", float("nan"))
    (tmp_path / "nandir.nii").write_bytes(bytes(raw))
    cases.append((str(tmp_path / "nandir.nii"),
                  "nandir.nii: the direction matrix has non-finite entries"))
    # ITK's NIfTI reader fills a cut file with zeros: taoreg checks the size.
    noise = sitk.GetImageFromArray(RNG.random((20, 20, 20)).astype(np.float32))
    write_image(noise, str(tmp_path / "noise.nii.gz"))
    full = (tmp_path / "noise.nii.gz").read_bytes()
    (tmp_path / "cut.nii.gz").write_bytes(full[:len(full) // 2])
    cases.append((str(tmp_path / "cut.nii.gz"), "cut.nii.gz: the compressed data is cut short"))
    (tmp_path / "cut.nii").write_bytes(gzip.decompress((tmp_path / "ok.nii.gz").read_bytes())[:400])
    cases.append((str(tmp_path / "cut.nii"), r"cut.nii: the file is truncated \(400 of 480 bytes\)"))
    for path, message in cases:
        with pytest.raises(InputError, match=message):
            read_image(path, "moving labels")
    with pytest.raises(InputError, match="spacing .* must be finite and positive"):
        bad = sitk.Image((2, 2, 2), sitk.sitkUInt8)
        bad.SetSpacing((1.0, float("inf"), 1.0))
        check_geometry(bad, "test image")


def test_read_labels(tmp_path):
    a = np.zeros((3, 4, 5), dtype=np.float32)
    a[1, 2, 3] = 4
    image = sitk.GetImageFromArray(a)
    image.SetSpacing((1.0, 2.0, 3.0))
    write_image(image, str(tmp_path / "labels.mha"))
    labels, array = read_labels(str(tmp_path / "labels.mha"), "moving labels")
    assert labels.GetPixelID() == sitk.sitkInt32 and labels.GetSpacing() == (1.0, 2.0, 3.0)
    assert array.dtype == np.int32 and array[1, 2, 3] == 4 and array.sum() == 4
    a[0, 1, 2] = 2.5
    write_image(sitk.GetImageFromArray(a), str(tmp_path / "soft.nrrd"))
    with pytest.raises(InputError, match=r"soft.nrrd holds non-integer values \(e.g. 2.5 at voxel "
                                         r"x=2, y=1, z=0\)"):
        read_labels(str(tmp_path / "soft.nrrd"), "moving labels")
    u8 = sitk.GetImageFromArray(np.arange(24, dtype=np.uint8).reshape(2, 3, 4))
    write_image(u8, str(tmp_path / "u8.mhd"))
    written = sorted(p.name for p in tmp_path.iterdir() if p.name.startswith("u8"))
    assert written == ["u8.mhd", "u8.zraw"]
    labels, array = read_labels(str(tmp_path / "u8.mhd"), "reference labels")
    assert labels.GetPixelID() == sitk.sitkUInt8
    assert np.array_equal(array, np.arange(24).reshape(2, 3, 4))
    with pytest.raises(InputError, match="cannot write .*nowhere.*does not exist"):
        write_image(u8, str(tmp_path / "nowhere" / "x.nii.gz"))


@pytest.mark.parametrize("text, message", [
    ("", "is empty"),
    ("\n\n", "is empty"),
    ("x,y,z\n", "has a header but no landmarks"),
    ("1,2,3\n4,5,6\n", "the first line must be a header naming the columns x,y,z"),
    ("x,y,name\n1,2,a\n", "the header has no column z"),
    ("x,y,z,X\n1,2,3,4\n", "column 'x' appears more than once"),
    ("x,y,z\n1,2,3\n4,five,6\n", "line 3: y value 'five' is not a number"),
    ("x,y,z\n1,2,nan\n", "line 2: z value 'nan' is not finite"),
    ("x,y,z\n1,2,3\n\n1,2\n", "line 4: 2 fields, but the header has 3"),
])
def test_read_landmarks_bad_inputs(tmp_path, text, message):
    path = tmp_path / "marks.csv"
    path.write_text(text)
    with pytest.raises(InputError, match="landmark file .*marks.csv.*" + message):
        read_landmarks(str(path))


def test_read_landmarks_missing_or_binary(tmp_path):
    with pytest.raises(InputError, match="landmark file .*none.csv does not exist"):
        read_landmarks(str(tmp_path / "none.csv"))
    (tmp_path / "bin.csv").write_bytes(bytes([0xFF, 0xFE, 0x00, 0x81]) * 10)
    with pytest.raises(InputError, match="bin.csv is not a text CSV file"):
        read_landmarks(str(tmp_path / "bin.csv"))


def test_written_files_are_not_private(tmp_path):
    """Results go through a private temporary file; once in place they have the mode any new
    file gets under the umask, so that colleagues and PACS exporters can read them."""
    import os

    old = os.umask(0o022)
    try:
        write_landmarks(str(tmp_path / "p.csv"), np.zeros((2, 3)))
        write_image(sitk.Image(4, 4, 4, sitk.sitkUInt8), str(tmp_path / "i.nii.gz"))
    finally:
        os.umask(old)
    for name in ("p.csv", "i.nii.gz"):
        assert os.stat(tmp_path / name).st_mode & 0o777 == 0o644, name
