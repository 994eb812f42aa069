"""Reference surfaces from label images: closed, outward, the organ's volume, in physical space."""
import numpy as np
import pytest

from taoreg.errors import InputError
from taoreg.imaging.refsurface import enclosed_volume, surfaces_from_labels
from taoreg.inverse.surfaces import count_open_edges
from taoreg.mesh.tetmesh import face_area_normals
from tests.helpers.labelimage import (
    DIRECTIONS,
    ORGANS,
    SHAPE,
    SPACING,
    TISSUE,
    grid,
    organ_labels,
    rotation_z,
    to_image,
)


@pytest.fixture(scope="module")
def labels():
    return organ_labels()


def test_reference_surfaces(labels):
    img = to_image(labels, DIRECTIONS["mirrored"])
    surfs = surfaces_from_labels(img, ORGANS + [TISSUE])
    for lab, s in surfs.items():
        assert count_open_edges(s.triangles) == 0
        vox = np.sum(labels == lab) * np.prod(SPACING)
        assert enclosed_volume(s.vertices, s.triangles) == pytest.approx(vox, rel=0.01)
    # Unsmoothed, without the volume offset: still closed and outward, a little smaller.
    raw = surfaces_from_labels(img, [2], smoothing_iterations=0, keep_volume=False)[2]
    v = enclosed_volume(raw.vertices, raw.triangles)
    assert 0.85 * np.sum(labels == 2) * np.prod(SPACING) < v < np.sum(labels == 2) * np.prod(SPACING)


@pytest.mark.parametrize("direction", ["tilted", "mirrored"])
def test_ball_surface_in_physical_space(direction):
    """A ball of radius 12 mm in 1 x 1 x 3 mm voxels: its surface vertices lie at 12 mm from
    its physical centre (SimpleITK's), also with the coarse axis tilted in space."""
    tilt = np.array([[1, 0, 0], [0, np.cos(0.5), -np.sin(0.5)], [0, np.sin(0.5), np.cos(0.5)]])
    d = rotation_z(30.0) @ tilt if direction == "tilted" else DIRECTIONS["mirrored"]
    radius, center = 12.0, np.array([19.6, 20.3, 9.8])
    idx = grid()
    lab = ((((idx - center) * SPACING) ** 2).sum(axis=-1) <= radius ** 2).astype(np.uint8) * 4
    img = to_image(lab, d)
    middle = np.array(img.TransformContinuousIndexToPhysicalPoint(tuple(center)))
    s = surfaces_from_labels(img, [4])[4]
    err = np.abs(np.linalg.norm(s.vertices - middle, axis=1) - radius)
    # The 3 mm slices leave steps at the poles: at most half a slice off, and rarely.
    assert err.mean() < 0.3 and np.percentile(err, 95) < 1.0 and err.max() < 0.5 * SPACING.max()
    raw = surfaces_from_labels(img, [4], smoothing_iterations=0)[4]
    assert err.mean() < 0.8 * np.abs(np.linalg.norm(raw.vertices - middle, axis=1) - radius).mean()
    # Outward: the area-weighted normals point away from the centre.
    n = face_area_normals(s.vertices, s.triangles)
    assert np.all(np.einsum("ij,ij->i", n, s.vertices[s.triangles].mean(axis=1) - middle) > 0)


def test_bad_input(labels):
    img = to_image(labels, np.eye(3))
    empty = to_image(np.zeros(SHAPE, np.uint8), np.eye(3))
    with pytest.raises(InputError, match="label 7 not in the image"):
        surfaces_from_labels(img, [7])
    with pytest.raises(InputError, match="label 2 not in the image"):
        surfaces_from_labels(empty, [2])
