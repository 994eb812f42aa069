"""CT-like images, label maps and landmarks of the phantom, before and after its deformation.

Every voxel centre is located in the fine simulation mesh: in the undeformed mesh for the
moving images, in the deformed one for the reference images, where the barycentric
pre-image x of the voxel centre y is the material point that moved there.  Intensities are
an analytic function of the material point (label intensity, a texture in the tissue that
moves with it, bright calcifications in the prostate), so the two images correspond
exactly through the true map, and the true displacement field D(y) = x - y comes out on the
way.  The label maps are drawn either from the same anatomy, or, as segmentations are, with
their contours perturbed (contour_noise: each image's labels are looked up at y + delta(y),
delta a smooth random field of its own).
"""
import numpy as np
import SimpleITK as sitk
from scipy import ndimage

from ..errors import InputError

from .anatomy import BLADDER, BONE, CENTRAL, IMAGE_LABEL, PROSTATE, RECTUM, TISSUE

HU = {TISSUE: 40.0, PROSTATE: 45.0, BLADDER: 10.0, RECTUM: -120.0, BONE: 700.0, CENTRAL: 45.0}
# The tissue's texture: plane waves of these wavelengths (mm) and this RMS (HU) in all
TEXTURE_WAVELENGTHS = (8.0, 30.0)
TEXTURE_HU = 25.0
TEXTURE_WAVES = 24
# Correlation length (mm) of the random field that perturbs a label map's contours
CONTOUR_NOISE_LENGTH = 6.0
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
    """A texture (HU) of material position, of features from 8 to 30 mm: the structure
    intensity methods can follow."""
    rng = np.random.default_rng(1000 + seed)
    direction = rng.normal(size=(TEXTURE_WAVES, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    k = direction * (2 * np.pi / rng.uniform(*TEXTURE_WAVELENGTHS, size=(TEXTURE_WAVES, 1)))
    phase = rng.uniform(0, 2 * np.pi, TEXTURE_WAVES)
    return TEXTURE_HU * np.sqrt(2.0 / TEXTURE_WAVES) * np.sin(x @ k.T + phase).sum(axis=1)


def intensity(x, region, landmarks, seed):
    """HU at material points x (k, 3) of the given regions."""
    hu = np.vectorize(HU.get, otypes=[float])(region)
    soft = (region == TISSUE)
    hu[soft] += texture(x[soft], seed)
    for c in landmarks:
        hu += CALCIFICATION_HU * np.exp(-np.sum((x - c) ** 2, axis=1) / (2 * CALCIFICATION_RADIUS ** 2))
    return hu


def contour_field(template, sigma, seed):
    """A smooth random displacement field on the template's grid, each component of RMS
    sigma (mm) and correlation length CONTOUR_NOISE_LENGTH: delta(y) at flat voxel indices."""
    rng = np.random.default_rng(seed)
    shape = tuple(reversed(template.GetSize()))
    sd = CONTOUR_NOISE_LENGTH / np.asarray(template.GetSpacing())[::-1]
    out = np.empty((int(np.prod(shape)), 3))
    for c in range(3):
        f = ndimage.gaussian_filter(rng.normal(size=shape), sd, mode="wrap")
        out[:, c] = (f * (sigma / f.std())).ravel()
    return out


def render(template, mesh, U, landmarks, seed, noise, deformed, contour_noise=0.0):
    """(labels, intensities, true displacement or None) on the template's grid.

    deformed=False: the moving images (the undeformed mesh); True: the reference images and
    the true ITK displacement field (reference point y -> moving point y + D(y)).
    contour_noise: RMS (mm, per component) of the perturbation of the label map's contours.
    """
    from ..grid import voxel_centres
    from ..mesh.locate import TetLocator

    positions = mesh.points + U if deformed else mesh.points
    loc = TetLocator(positions, mesh.tets)
    n = int(np.prod(template.GetSize()))
    labels = np.zeros(n, dtype=np.uint8)
    hu = np.full(n, -1000.0, dtype=np.float32)  # air outside the body
    field = np.zeros((n, 3)) if deformed else None
    delta = contour_field(template, contour_noise, 7919 * seed + (1 if deformed else 0)) if contour_noise else None
    drawn = np.vectorize(lambda r: IMAGE_LABEL.get(r, r), otypes=[np.int64])
    for s in range(0, n, CHUNK):
        y = voxel_centres(template, s, min(n, s + CHUNK))
        cell, bary = loc.locate(y)
        inside = cell >= 0
        x = np.einsum("ka,kai->ki", bary[inside], mesh.points[mesh.tets[cell[inside]]])
        region = mesh.regions[cell[inside]]
        idx = np.flatnonzero(inside) + s
        if delta is None:
            labels[idx] = drawn(region)
        else:  # the segmentation's contours, not the anatomy's
            seg, _ = loc.locate(y + delta[s:s + len(y)])
            labels[s + np.flatnonzero(seg >= 0)] = drawn(mesh.regions[seg[seg >= 0]])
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

    from ..mesh.tetmesh import boundary_faces

    # the prostate's outer surface: its central zone is prostate too
    faces, inner, _ = boundary_faces(mesh.tets, np.where(mesh.regions == CENTRAL, PROSTATE, mesh.regions))
    vertices = mesh.points[np.unique(faces[inner == PROSTATE])]
    tree = cKDTree(vertices)
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    from ..mesh.locate import TetLocator

    loc = TetLocator(mesh.points, mesh.tets)
    chosen = []
    for _ in range(200):
        p = rng.uniform(lo, hi, size=(256, 3))
        cell, _ = loc.locate(p)
        ok = (cell >= 0)
        ok[ok] = np.isin(mesh.regions[cell[ok]], (PROSTATE, CENTRAL))
        d, _ = tree.query(p)
        for q in p[ok & (d > clearance)]:
            if all(np.linalg.norm(q - c) > 2 * clearance for c in chosen):
                chosen.append(q)
            if len(chosen) == count:
                return np.array(chosen)
    raise InputError(f"could not place {count} landmarks {clearance:g} mm inside the prostate and "
                     f"{2 * clearance:g} mm apart (found {len(chosen)}): ask for fewer `landmarks` or a larger `scale`")
