"""The synthetic label image of the meshing and reference-surface tests.

40 x 40 x 20 voxels of 1 x 1 x 3 mm, rotated 30 degrees about z (or mirrored), a box of tissue
(label 1), an ellipsoid cut in two halves that touch on a flat interface (labels 2 and 3), and a
small label 5 that is not asked for (it becomes tissue).  The organs are defined in voxel indices
with physical sizes, and the tests map points with SimpleITK's own transforms, so a wrong origin,
spacing or direction in taoreg shows.
"""
import numpy as np
import SimpleITK as sitk
from scipy.spatial import cKDTree

from taoreg.inverse.distance import closest_points_on_triangles

SHAPE = (40, 40, 20)  # x, y, z


SPACING = np.array([1.0, 1.0, 3.0])


CENTER = np.array([20, 20, 10])  # voxel index of the ellipsoid's centre


RADII = np.array([12.0, 10.0, 20.0])  # mm


ORGANS = [2, 3]


TISSUE = 1


OPTS = dict(margin_mm=6.0, size_mm=3.0, facet_distance_mm=0.5, seed=0)


def rotation_z(deg):
    t = np.radians(deg)
    return np.array([[np.cos(t), -np.sin(t), 0], [np.sin(t), np.cos(t), 0], [0, 0, 1.0]])


DIRECTIONS = {"rotated": rotation_z(30.0), "mirrored": rotation_z(30.0) @ np.diag([1.0, -1.0, 1.0])}


def grid():
    return np.stack(np.meshgrid(*[np.arange(n) for n in SHAPE], indexing="ij"), axis=-1)


def to_image(lab_xyz, direction, spacing=SPACING, origin=(-20.0, 15.0, 7.0)):
    img = sitk.GetImageFromArray(np.ascontiguousarray(lab_xyz.transpose(2, 1, 0)))
    img.SetSpacing(tuple(float(s) for s in spacing))
    img.SetOrigin(origin)
    img.SetDirection(tuple(direction.ravel()))
    return img


def organ_labels():
    idx = grid()
    inside = ((((idx - CENTER) * SPACING / RADII) ** 2).sum(axis=-1) <= 1.0)
    lab = np.zeros(SHAPE, np.uint8)
    lab[4:36, 4:36, 1:19] = TISSUE
    lab[inside & (idx[..., 0] < CENTER[0])] = 2
    lab[inside & (idx[..., 0] >= CENTER[0])] = 3
    lab[5:9, 5:9, 2:5] = 5
    return lab


def to_index(img, points):
    """Continuous voxel indices of physical points, by SimpleITK (independent of taoreg)."""
    return np.array([img.TransformPhysicalPointToContinuousIndex(tuple(map(float, p))) for p in points])


def surface_distance(points, surf):
    """Distance from each point to a triangle surface (closest of the 16 nearest triangles)."""
    tri = surf.vertices[surf.triangles]
    _, near = cKDTree(tri.mean(axis=1)).query(points, k=16)
    p = np.repeat(points, 16, axis=0)
    t = tri[near.ravel()]
    q = closest_points_on_triangles(p, t[:, 0], t[:, 1], t[:, 2])
    return np.linalg.norm(p - q, axis=1).reshape(-1, 16).min(axis=1)
