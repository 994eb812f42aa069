"""CT-like images, label maps and landmarks of the phantom, before and after its deformation.

Every voxel centre is located in the fine simulation mesh: in the undeformed mesh for the
moving images, in the deformed one for the reference images, where the barycentric
pre-image x of the voxel centre y is the material point that moved there.  Intensities are
an analytic function of the material point (label intensity, a smooth texture in the
tissue, bright calcifications in the prostate), so the two images correspond exactly
through the true map, and the true displacement field D(y) = x - y comes out on the way.
"""
import numpy as np
import SimpleITK as sitk

from . import BLADDER, BONE, PROSTATE, RECTUM, TISSUE

HU = {TISSUE: 40.0, PROSTATE: 45.0, BLADDER: 10.0, RECTUM: -120.0, BONE: 700.0}
CALCIFICATION_HU = 600.0
CALCIFICATION_RADIUS = 1.5  # mm (Gaussian sigma of the bright spot)
CHUNK = 500000


def grid(extent_lo, extent_hi, spacing):
    """An empty image covering [lo, hi] (mm) with the given spacing, identity direction."""
    lo, hi = np.asarray(extent_lo, float), np.asarray(extent_hi, float)
    h = np.asarray(spacing, float)
    size = np.floor((hi - lo) / h).astype(int) + 1
    img = sitk.Image([int(s) for s in size], sitk.sitkFloat32)
    img.SetSpacing(tuple(h))
    img.SetOrigin(tuple(lo + 0.5 * ((hi - lo) - (size - 1) * h)))  # centred in the extent
    return img


def texture(x, seed):
    """A smooth texture (HU) of material position: the structure intensity methods can follow."""
    rng = np.random.default_rng(1000 + seed)
    k = rng.normal(size=(6, 3)) * (2 * np.pi / 35.0)
    phase = rng.uniform(0, 2 * np.pi, 6)
    return 12.0 * np.sin(x @ k.T + phase).mean(axis=1) * np.sqrt(6)


def intensity(x, region, landmarks, seed):
    """HU at material points x (k, 3) of the given regions."""
    hu = np.vectorize(HU.get, otypes=[float])(region)
    soft = (region == TISSUE)
    hu[soft] += texture(x[soft], seed)
    for c in landmarks:
        hu += CALCIFICATION_HU * np.exp(-np.sum((x - c) ** 2, axis=1) / (2 * CALCIFICATION_RADIUS ** 2))
    return hu


def render(template, mesh, U, landmarks, seed, noise, deformed):
    """(labels, intensities, true displacement or None) on the template's grid.

    deformed=False: the moving images (the undeformed mesh); True: the reference images and
    the true ITK displacement field (reference point y -> moving point y + D(y)).
    """
    from ..imaging.grid import voxel_centres
    from ..mesh.locate import TetLocator

    positions = mesh.points + U if deformed else mesh.points
    loc = TetLocator(positions, mesh.tets)
    n = int(np.prod(template.GetSize()))
    labels = np.zeros(n, dtype=np.uint8)
    hu = np.full(n, -1000.0, dtype=np.float32)  # air outside the body
    field = np.zeros((n, 3)) if deformed else None
    for s in range(0, n, CHUNK):
        y = voxel_centres(template, s, min(n, s + CHUNK))
        cell, bary = loc.locate(y)
        inside = cell >= 0
        x = np.einsum("ka,kai->ki", bary[inside], mesh.points[mesh.tets[cell[inside]]])
        region = mesh.regions[cell[inside]]
        idx = np.flatnonzero(inside) + s
        labels[idx] = region
        hu[idx] = intensity(x, region, landmarks, seed)
        if deformed:
            field[idx] = x - y[inside]
    rng = np.random.default_rng(2 * seed + (1 if deformed else 0))
    hu += rng.normal(0.0, noise, size=n).astype(np.float32)
    shape = tuple(reversed(template.GetSize()))  # sitk arrays are [z, y, x], x fastest
    out = []
    for arr, kind in ((labels, sitk.sitkUInt8), (hu, sitk.sitkFloat32)):
        img = sitk.GetImageFromArray(arr.reshape(shape))
        img.CopyInformation(template)
        out.append(sitk.Cast(img, kind))
    if deformed:
        f = sitk.GetImageFromArray(field.reshape(shape + (3,)), isVector=True)
        f.CopyInformation(template)
        out.append(sitk.Cast(f, sitk.sitkVectorFloat64))
    else:
        out.append(None)
    return tuple(out)


def place_landmarks(mesh, count, rng, clearance=4.0):
    """Calcification centres inside the prostate, at least `clearance` mm from its surface."""
    from scipy.spatial import cKDTree

    from ..inverse.surfaces import boundary_surface

    surf = boundary_surface(mesh, PROSTATE)
    tree = cKDTree(surf.vertices)
    lo, hi = surf.vertices.min(axis=0), surf.vertices.max(axis=0)
    from ..mesh.locate import TetLocator

    loc = TetLocator(mesh.points, mesh.tets)
    chosen = []
    for _ in range(200):
        p = rng.uniform(lo, hi, size=(256, 3))
        cell, _ = loc.locate(p)
        ok = (cell >= 0)
        ok[ok] = mesh.regions[cell[ok]] == PROSTATE
        d, _ = tree.query(p)
        for q in p[ok & (d > clearance)]:
            if all(np.linalg.norm(q - c) > 2 * clearance for c in chosen):
                chosen.append(q)
            if len(chosen) == count:
                return np.array(chosen)
    raise RuntimeError("could not place the landmarks in the prostate")
