"""A phantom case with known truth, written as files: the moving and reference label images and
CT-like images, the landmarks (calcifications in the prostate) with their true positions, the
true displacement field (ITK convention, reference -> moving) and truth.json.

The reference is our forward model on a fine mesh (another mesh than any registration
uses), with pressure on the bladder and rectum walls and the given stiffnesses.
"""
import json
import os
import time

import numpy as np

from .. import output
from ..errors import InputError
from . import BONE, NAMES, Geometry, pelvis_mesh, simulate

# The truth's Young's moduli (kPa) and wall pressures (kPa) of the nominal case (seed 0).
TRUE_E = {None: 10.0, 2: 30.0, 3: 5.0, 4: 5.0, 5: 1e3}
PRESSURE = {3: 20.0, 4: 15.0}


def make_phantom(comm, folder, seed=0, scale=1.0, spacing=(1.0, 1.0, 2.0), h=3.0, E=None, poisson=0.45,
                 pressure=None, n_landmarks=4, noise=8.0, log=print):
    """Collective: write a phantom case into `folder`; returns its truth (a dict) on every rank.

    seed: 0 the nominal anatomy, others vary sizes, positions, the prostate's stiffness and
    the loads; scale: of the anatomy; spacing: of the images (mm); h: element size of the
    truth mesh (mm); E, pressure: labelmaps (kPa; default TRUE_E, PRESSURE); poisson: of the
    truth; n_landmarks: calcifications in the prostate; noise: image noise (HU).
    """
    if scale <= 0 or h <= 0 or len(spacing) != 3 or min(spacing) <= 0 or noise < 0 or n_landmarks < 0:
        raise InputError("`scale`, `h`, `spacing` (3 values) must be > 0, `noise` and `n_landmarks` >= 0",
                         collective=True)
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    geo, E, pressure = patient(rng, seed, scale, E, pressure)
    mesh = pelvis_mesh(h, geo) if comm.rank == 0 else None
    log(f"phantom: seed {seed}: truth mesh {len(mesh.tets) if mesh else ''} tetrahedra (h = {h:g} mm)")
    U = simulate(comm, mesh, E, pressure, fixed_labels=(BONE,), fix_outer_boundary=True, poisson=poisson)
    truth = None
    if comm.rank == 0:
        files, marks, marks_r, size = render_case(mesh, U, geo, spacing, n_landmarks, rng, seed, noise, scale)
        truth = dict(seed=seed, scale=scale, E={("default" if k is None else str(k)): v for k, v in E.items()},
                     pressure={str(k): v for k, v in pressure.items()}, poisson=poisson,
                     labels={str(k): v for k, v in NAMES.items()}, truth_tetrahedra=len(mesh.tets),
                     max_displacement_mm=float(np.abs(U).max()), geometry=geo.__dict__,
                     landmark_displacement_mm=np.linalg.norm(marks_r - marks, axis=1).tolist())
        write_case(folder, files, marks, marks_r, truth)
        log(f"phantom: wrote {folder}/ (images {size} at {tuple(spacing)} mm, "
            f"{len(marks)} landmarks, max displacement {truth['max_displacement_mm']:.2f} mm) "
            f"in {time.perf_counter() - t0:.1f} s")
    comm.Barrier()
    return comm.bcast(truth, root=0)


def patient(rng, seed, scale, E, pressure):
    """The anatomy, the moduli and the pressures of the case of this seed."""
    E = dict(E or TRUE_E)
    pressure = dict(pressure or PRESSURE)
    geo = (Geometry() if seed == 0 else Geometry().jittered(rng)).scaled(scale)
    if seed:
        # another patient: other stiffness ratio and loads too
        E[2] = E.get(2, E.get(None)) * rng.uniform(0.6, 1.6)
        pressure = {k: v * rng.uniform(0.6, 1.4) for k, v in pressure.items()}
    return geo, E, pressure


def render_case(mesh, U, geo, spacing, n_landmarks, rng, seed, noise, scale):
    """Rank 0: the case's images {name: image}, its landmarks before and after, and the size
    of the images."""
    from ..imaging.fields import transport_points
    from .synth import grid, place_landmarks, render

    half = np.array(geo.block) / 2 - 2.0 * scale
    template = grid(-half, half, spacing)
    marks = place_landmarks(mesh, n_landmarks, rng) if n_landmarks else np.zeros((0, 3))
    labels_m, image_m, _ = render(template, mesh, np.zeros_like(U), marks, seed, noise, deformed=False)
    labels_r, image_r, field = render(template, mesh, U, marks, seed, noise, deformed=True)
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
