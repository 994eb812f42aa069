"""Small SimpleITK grids built in code for the tests (as meshes.py builds meshes)."""
import numpy as np
import SimpleITK as sitk

from taoreg.grid import voxel_centres

SIZE = (48, 48, 24)
SPACING = (1.0, 1.0, 2.0)


def grid(direction=np.eye(3), size=SIZE, spacing=SPACING):
    """A float image of `size` voxels, centred at the origin, with the given direction."""
    img = sitk.Image(size, sitk.sitkFloat32)
    img.SetSpacing(spacing)
    R = np.asarray(direction, dtype=float)
    img.SetOrigin(tuple(-R @ ((np.array(size) - 1) / 2 * np.array(spacing))))
    img.SetDirection(tuple(R.ravel()))
    return img


def voxel_points(img):
    """Physical coordinates of every voxel: (nz, ny, nx, 3), GetArrayFromImage's order."""
    return voxel_centres(img).reshape(*img.GetSize()[::-1], 3)


def image(array, like, vector=False):
    """An image of `array` ([z, y, x] or [z, y, x, 3]) on the grid of `like`."""
    out = sitk.GetImageFromArray(array, isVector=vector)
    out.CopyInformation(like)
    return out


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
