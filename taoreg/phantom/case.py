"""A phantom case with known truth, written as files: the moving and reference label images and
CT-like images, the landmarks (calcifications in the prostate) with their true positions, the
true displacement field (ITK convention, reference -> moving) and truth.json.

The reference is our forward model on a fine gmsh mesh (another mesh than any registration
uses): pressure on the bladder and rectum walls where they face the tissue, the prostate
passive, the bone fixed and the body's outer surface free, with the given stiffnesses.  The
prostate moves by 3-7 mm and turns a little; the tissue's texture moves with it.

Variants make the case hard in the ways real images are (Variant, VARIANTS): a prostate of
two stiffnesses, another Poisson ratio in the tissue than in the organs, a load on part of
the rectal wall only (a balloon's: a segment of the rectum, off-centre of the prostate),
label maps whose contours are perturbed independently on both images.  Others move the
anatomy by other loads than the model's (taoreg.phantom.loads): the rectum's alone, a
pressure in the prostate too, a probe pressed on the perineum, the pelvic floor lifted (a
displacement prescribed on the block's inferior face), soft organs moved by two faces of
the block, gravity (a change of posture).  LPS mm, kPa, mN; collective (make_phantom)
unless a function says rank 0.
"""
import json
import os
import time
from dataclasses import dataclass, field

import numpy as np

from .. import output
from ..mesh.tetmesh import signed_volumes
from ..errors import InputError
from ..parallel import on_root
from .anatomy import BLADDER, BONE, CENTRAL, NAMES, PROSTATE, RECTUM, TISSUE, Geometry, pelvis_mesh
from .loads import variant_loads
from .simulation import simulate

# The truth's Young's moduli (kPa) and wall pressures (kPa) of the nominal case (seed 0).
TRUE_E = {None: 5.0, 2: 15.0, 3: 3.0, 4: 3.0, 5: 1e3}
PRESSURE = {3: 10.0, 4: 10.0}


@dataclass(frozen=True)
class Variant:
    """How a phantom case departs from the model a registration fits.

    central_zone: size of the prostate's central zone relative to the prostate, and
    central_ratio its E over the rest of the prostate's (a prostate of two stiffnesses);
    poisson: the truth's Poisson ratios (a labelmap); rectal_segment: the part (z0, z1) of
    the rectum the rectal pressure acts on, in mm along its axis from the prostate's centre,
    with smooth ends (None: all of it), and rectal_scale a factor of the rectal pressure;
    contour_noise: RMS (mm, per component) of the
    independent perturbation of each image's label contours (0: the labels are the anatomy's);
    bladder_scale: a factor of the bladder's pressure; material: the truth's
    (taoreg.fem.forward.MATERIALS: "neohookean" for finite strain, large motion).

    The loads beyond the bladder's and rectum's (taoreg.phantom.loads): prostate_scale, a
    pressure on the prostate's wall too, this factor of the mean of the bladder's and the
    rectum's (before their scales; 0: the prostate passive); organ_E: {label: factor}, the
    E of those organs as a factor of the tissue's; probe: (face, radius mm, edge mm,
    pressure kPa), a probe's pressure pushing into the body on a disc of a face of the
    block (loads.FACES) centred on the prostate, with a smooth edge; moved_faces: ((face,
    amplitude mm, radius mm), ...), displacements prescribed on discs of those faces, along
    their inward normal, a smooth bump; gravity: (gx, gy, gz) in standard gravities, a body
    force on all of the body (of density loads.DENSITY).  Seeds vary neither of the last three;
    their lengths (mm) are at scale 1 and scale with the anatomy.
    """

    central_zone: float = 0.0
    central_ratio: float = 1.0
    poisson: dict = field(default_factory=lambda: {None: 0.45})
    rectal_segment: tuple = None
    rectal_scale: float = 1.0
    contour_noise: float = 0.0
    bladder_scale: float = 1.0
    material: str = "linear"
    prostate_scale: float = 0.0
    organ_E: dict = field(default_factory=dict)
    probe: tuple = None
    moved_faces: tuple = ()
    gravity: tuple = None


VARIANTS = {
    "clean": Variant(),
    "heterogeneous": Variant(central_zone=0.6, central_ratio=3.0),
    "poisson": Variant(poisson={None: 0.3, 2: 0.45, 3: 0.45, 4: 0.45, 5: 0.3}),
    "partial": Variant(rectal_segment=(-10.0, 30.0), rectal_scale=0.6),
    "noisy": Variant(contour_noise=0.5),
    "hard": Variant(central_zone=0.6, central_ratio=3.0, poisson={None: 0.3, 2: 0.45, 3: 0.45, 4: 0.45, 5: 0.3},
                    rectal_segment=(-10.0, 30.0), rectal_scale=0.6, contour_noise=0.5),
    # finite strain: the truth neo-Hookean, the bladder's volume about 1.8 times its own
    "large": Variant(material="neohookean", bladder_scale=0.65, rectal_scale=0.65),
    # small strain (0.3 of the pressures, a linear truth): where the two materials must agree
    "small": Variant(bladder_scale=0.3, rectal_scale=0.3),
    # Other loads than the registration's model (issue 31); the prostate's motion on seeds 1
    # and 2 at h = 3 mm in the comments.  The rectum's pressure alone (1-5 mm, 2-11 mm: the
    # seeds' rectal pressures differ by 1.8 times)
    "rectum": Variant(bladder_scale=0.0, rectal_scale=1.2),
    # a pressure in the prostate too (not passive), a quarter of the others', which it
    # resists (1.6-4.5 mm, 1-6 mm)
    "allthree": Variant(prostate_scale=0.25, bladder_scale=1.15, rectal_scale=1.15),
    # a probe pressed on the perineum below the prostate, the organs' pressures small (2-4.5 mm)
    "probe": Variant(bladder_scale=0.2, rectal_scale=0.2, probe=("inferior", 15.0, 10.0, 3.0)),
    # the pelvic floor lifted by 12 mm: a bump prescribed on the inferior face, the organs'
    # pressures small (2-4 mm)
    "boundary": Variant(bladder_scale=0.2, rectal_scale=0.2, moved_faces=(("inferior", 12.0, 50.0),)),
    # soft bladder and rectum moved by two faces of the block, no pressure (2-4 mm)
    "lunglike": Variant(organ_E={BLADDER: 0.25, RECTUM: 0.25}, bladder_scale=0.0, rectal_scale=0.0,
                        moved_faces=(("inferior", 7.0, 70.0), ("posterior", 6.0, 70.0))),
    # a change of posture: gravity towards the back, 0.6 g, the organs' pressures small (2-6 mm, 2-7.5 mm)
    "gravity": Variant(bladder_scale=0.2, rectal_scale=0.2, gravity=(0.0, 0.6, 0.0)),
}


def make_phantom(comm, folder, seed=0, scale=1.0, spacing=(1.0, 1.0, 2.0), h=3.0, E=None, poisson=None,
                 pressure=None, n_landmarks=4, noise=8.0, variant="clean", bladder_radius=None, log=print):
    """Collective: write a phantom case into `folder`; returns its truth (a dict) on every rank.

    seed: 0 the nominal anatomy, others vary sizes, positions, the prostate's stiffness and
    the loads; scale: of the anatomy; spacing: of the images (mm); h: element size of the
    truth mesh (mm); E, pressure: labelmaps (kPa; default TRUE_E, PRESSURE); poisson: the
    truth's Poisson ratio, one or a labelmap (default: the variant's); n_landmarks:
    calcifications in the prostate; noise: image noise (HU); variant: a name of VARIANTS;
    bladder_radius: of the (scaled) anatomy's bladder in mm (None: the anatomy's), which still
    sits on the prostate: a full bladder is the large organ of a clinical-size case.  The truth must not fold: a case whose true map inverts an element is refused.
    """
    if scale <= 0 or h <= 0 or len(spacing) != 3 or min(spacing) <= 0 or noise < 0 or n_landmarks < 0:
        raise InputError("`scale`, `h`, `spacing` (3 values) must be > 0, `noise` and `n_landmarks` >= 0",
                         collective=True)
    if variant not in VARIANTS:
        raise InputError(f"`variant`: {variant!r} is not one of {', '.join(VARIANTS)}", collective=True)
    var = VARIANTS[variant]
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    geo, E, pressure = patient(rng, seed, scale, E, pressure, var)
    if bladder_radius is not None:
        geo = full_bladder(geo, bladder_radius, scale)
    poisson = var.poisson if poisson is None else poisson
    mesh = pelvis_mesh(h, geo) if comm.rank == 0 else None
    log(f"phantom: seed {seed}, variant {variant}: truth mesh {len(mesh.tets) if mesh else ''} tetrahedra "
        f"(h = {h:g} mm)")
    U, loads = true_motion(comm, mesh, geo, var, E, pressure, poisson, scale)
    truth = None
    if comm.rank == 0:
        motion = prostate_motion(mesh, U)
        files, marks, marks_r, size = render_case(mesh, U, geo, spacing, n_landmarks, rng, seed, noise, scale,
                                                  var.contour_noise)
        truth = truth_record(mesh, U, geo, var, dict(seed=seed, variant=variant, scale=scale), E, pressure,
                             poisson, motion, marks, marks_r)
        if loads:
            truth["loads"] = loads
        write_case(folder, files, marks, marks_r, truth)
        log(f"phantom: wrote {folder}/ (images {size} at {tuple(spacing)} mm, {len(marks)} landmarks, the "
            f"prostate moved {motion['displacement_min_mm']:.1f}-{motion['displacement_max_mm']:.1f} mm and turned "
            f"{motion['rotation_deg']:.1f} deg, max displacement {truth['max_displacement_mm']:.2f} mm) "
            f"in {time.perf_counter() - t0:.1f} s")
    comm.Barrier()
    return comm.bcast(truth, root=0)


def true_motion(comm, mesh, geo, var, E, pressure, poisson, scale=1.0):
    """Collective: the truth's displacement (n, 3) on the phantom's mesh, and the record of
    the variant's loads beyond the walls' pressures (taoreg.phantom.loads), on rank 0 (None
    elsewhere).  The bone is fixed, the outer boundary free but where the variant moves it."""
    forces, prescribed, loads = on_root(comm, variant_loads, mesh, geo, var, scale) or (None, None, None)
    U = simulate(comm, mesh, E, pressure, fixed_labels=(BONE,), fix_outer_boundary=False, poisson=poisson,
                 profile=rectal_profile(geo, var.rectal_segment), material=var.material,
                 passive=() if var.prostate_scale else (PROSTATE,), forces=forces, prescribed=prescribed)
    return U, loads


def truth_record(mesh, U, geo, var, head, E, pressure, poisson, motion, marks, marks_r):
    """Rank 0: truth.json's content (head first: seed, variant, scale)."""
    label_map = lambda m: {("default" if k is None else str(k)): v for k, v in m.items()}  # noqa: E731
    return dict(head, E=label_map(E), pressure={str(k): v for k, v in pressure.items()},
                poisson=label_map(poisson) if isinstance(poisson, dict) else poisson,
                rectal_segment_mm=var.rectal_segment, contour_noise_mm=var.contour_noise,
                material=var.material, bladder_radius_mm=geo.bladder_radius,
                bladder_volume_ratio=volume_ratio(mesh, U, BLADDER),
                labels={str(k): v for k, v in NAMES.items()}, truth_tetrahedra=len(mesh.tets),
                max_displacement_mm=float(np.abs(U).max()), geometry=geo.__dict__, prostate=motion,
                landmark_displacement_mm=np.linalg.norm(marks_r - marks, axis=1).tolist())


def patient(rng, seed, scale, E, pressure, variant):
    """The anatomy, the moduli and the pressures of the case of this seed and variant."""
    E = dict(E or TRUE_E)
    pressure = dict(pressure or PRESSURE)
    geo = (Geometry() if seed == 0 else Geometry().jittered(rng)).scaled(scale)
    if seed:
        # another patient: other stiffness ratio and loads too
        E[2] = E.get(2, E.get(None)) * rng.uniform(0.6, 1.6)
        pressure = {k: v * rng.uniform(0.6, 1.4) for k, v in pressure.items()}
    if variant.prostate_scale and PROSTATE not in pressure:
        walls = [pressure[k] for k in (BLADDER, RECTUM) if k in pressure]
        pressure[PROSTATE] = variant.prostate_scale * float(np.mean(walls)) if walls else 0.0
    for label, factor in variant.organ_E.items():
        E[label] = factor * E.get(None, TRUE_E[None])
    if RECTUM in pressure:
        pressure[RECTUM] *= variant.rectal_scale
    if BLADDER in pressure:
        pressure[BLADDER] *= variant.bladder_scale
    if variant.central_zone > 0:
        geo.central_zone = variant.central_zone
        E[CENTRAL] = variant.central_ratio * E.get(PROSTATE, E.get(None))
    return geo, E, pressure


def full_bladder(geo, radius, scale):
    """The anatomy with a bladder of this radius (mm), on the prostate as before (it overlaps
    it by 4 mm at scale 1), refused in one line when it would not fit inside the images."""
    top = geo.prostate_center[2] + geo.prostate_radii[2]
    centre = (geo.bladder_center[0], geo.bladder_center[1], top + radius - 4.0 * scale)
    lo = np.array(geo.block_center) - np.array(geo.block) / 2 + 2.0 * scale  # the images' extent
    hi = np.array(geo.block_center) + np.array(geo.block) / 2 - 2.0 * scale
    walls = geo.side_walls_x[0]
    if not radius > 0 or np.any(np.array(centre) - radius < lo + 2.0) or np.any(np.array(centre) + radius > hi - 2.0) \
            or abs(centre[0]) + radius > walls:
        raise InputError(f"`bladder_radius` {radius:g} mm: the bladder would not fit inside the images and "
                         f"between the side walls at scale {scale:g}", collective=True)
    g = geo.scaled(1.0)
    g.bladder_radius, g.bladder_center = float(radius), centre
    return g


def rectal_profile(geo, segment, edge=8.0):
    """The rectal pressure's variation over the rectal wall: 1 on the segment (z0, z1) (mm
    along the axis from the prostate's centre), falling smoothly (cos^2 over `edge` mm) to 0
    beyond its ends; None (uniform) when segment is None."""
    if segment is None:
        return None
    z0, z1 = np.asarray(segment) + geo.prostate_center[2]

    def profile(label, points):
        if label != RECTUM:
            return np.ones(len(points))
        beyond = np.maximum(z0 - points[:, 2], points[:, 2] - z1)
        t = np.clip(beyond / edge, 0.0, 1.0)
        return np.cos(0.5 * np.pi * t) ** 2

    return profile


def prostate_motion(mesh, U):
    """How the prostate moved: its nodes' displacements (min, mean, max), the rigid motion
    that fits them best (translation, rotation angle) and what that leaves (RMS); and the
    true map's smallest det(I + grad u), which must be positive."""
    from ..fem.element import deformation_jacobians

    det = deformation_jacobians(mesh.points, mesh.tets, U)
    if det.min() <= 0:
        raise InputError(f"the truth folds ({int(np.sum(det <= 0))} tetrahedra with det(I + grad u) <= 0): "
                         f"lower the pressures or stiffen the tissue")
    nodes = np.unique(mesh.tets[np.isin(mesh.regions, (PROSTATE, CENTRAL))])
    X, Y = mesh.points[nodes], mesh.points[nodes] + U[nodes]
    cx, cy = X.mean(axis=0), Y.mean(axis=0)
    W, _, Vt = np.linalg.svd((X - cx).T @ (Y - cy))
    R = Vt.T @ np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ W.T))]) @ W.T
    fit = (X - cx) @ R.T + cy
    u = np.linalg.norm(U[nodes], axis=1)
    return dict(displacement_min_mm=float(u.min()), displacement_mean_mm=float(u.mean()),
                displacement_max_mm=float(u.max()), translation_mm=float(np.linalg.norm(cy - cx)),
                rotation_deg=float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)))),
                nonrigid_rms_mm=float(np.sqrt(np.mean(np.sum((Y - fit) ** 2, axis=1)))),
                truth_min_jacobian=float(det.min()), tissue_min_jacobian=float(det[mesh.regions == TISSUE].min()))


def volume_ratio(mesh, U, label):
    """The volume of region `label` deformed by U over its volume."""
    P = mesh.tets[mesh.regions == label]
    return float(np.abs(signed_volumes(mesh.points + U, P)).sum() / np.abs(signed_volumes(mesh.points, P)).sum())


def render_case(mesh, U, geo, spacing, n_landmarks, rng, seed, noise, scale, contour_noise=0.0):
    """Rank 0: the case's images {name: image}, its landmarks before and after, and the size
    of the images; contour_noise: of the label maps (see synth.render)."""
    from ..imaging.fields import transport_points
    from .synth import grid, place_landmarks, render

    half = np.array(geo.block) / 2 - 2.0 * scale
    template = grid(np.array(geo.block_center) - half, np.array(geo.block_center) + half, spacing)
    marks = place_landmarks(mesh, n_landmarks, rng) if n_landmarks else np.zeros((0, 3))
    labels_m, image_m, _ = render(template, mesh, np.zeros_like(U), marks, seed, noise, False, contour_noise)
    labels_r, image_r, field = render(template, mesh, U, marks, seed, noise, True, contour_noise)
    marks_r, _ = transport_points(marks, mesh.points, mesh.tets, U)
    files = dict(moving_labels=labels_m, moving_image=image_m, reference_labels=labels_r,
                 reference_image=image_r, true_displacement=field)
    return files, marks, marks_r, template.GetSize()


def write_case(folder, images, marks, marks_r, truth):
    """Rank 0: the images, the landmarks and truth.json into folder, staged."""
    from ..imaging.io import write_image
    from ..imaging.landmarks import write_landmarks

    os.makedirs(folder, exist_ok=True)
    with output.Staging(folder) as st:
        for name, img in images.items():
            write_image(img, st.path(name + ".nii.gz"))
        names = [f"calcification{i + 1}" for i in range(len(marks))]
        write_landmarks(st.path("landmarks_moving.csv"), marks, names)
        write_landmarks(st.path("landmarks_reference.csv"), marks_r, names)
        with open(st.path("truth.json"), "w") as fh:
            json.dump(truth, fh, indent=2, default=float)
