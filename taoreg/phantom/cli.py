"""python -m taoreg.phantom -options_file options/phantom.opts: the phantom generator.

Builds a pelvis-like phantom with known truth: the moving and reference label images and
CT-like images, the landmarks (calcifications in the prostate) with their true positions,
and the true displacement field.  The reference is our forward model on a fine mesh, with
pressure on the bladder and rectum walls and the stiffnesses chosen by options.
"""
import sys


def main():
    from ..app.startup import init_petsc

    want_help = init_petsc(sys.argv, program="phantom")
    from ..app.run import run_app

    return run_app(run_phantom, table=_table(), prefix="phantom_", want_help=want_help,
                   intro=["taoreg.phantom options (the truth simulation's solver: -elast_*):"])


def _table():
    from ..app.options import Option  # imports PETSc: only after init_petsc()

    S = []

    def add(name, kind, default, help, choices=(), default_text=None):
        S.append(Option(name, kind, default, help, "phantom", tuple(choices), default_text))

    add("output", "path", "out/phantom", "folder for the images, landmarks and truth")
    add("seed", "int", 0, "0: the nominal anatomy; other values vary sizes, positions, stiffness and loads")
    add("scale", "real", 1.0, "scale of the anatomy (1: a prostate of about 40 x 30 x 32 mm)")
    add("spacing", "reals", (1.0, 1.0, 2.0), "voxel spacing of the images (mm), x,y,z")
    add("truth_mesh_size", "real", 3.0, "element size of the fine mesh of the truth simulation (mm)")
    add("E", "labelmap", {None: 10.0, 2: 30.0, 3: 5.0, 4: 5.0, 5: 1e3},
        "Young's modulus (kPa) of the truth, default and LABEL:VALUE (1 tissue, 2 prostate, 3 bladder, "
        "4 rectum, 5 bone)")
    add("poisson", "real", 0.45, "Poisson ratio of the truth")
    add("pressure", "labelmap", {3: 20.0, 4: 15.0}, "pressure (kPa) on the bladder and rectum walls")
    add("landmarks", "int", 4, "number of calcifications (landmarks) in the prostate")
    add("noise", "real", 8.0, "standard deviation of the image noise (HU)")
    add("quiet", "bool", False, "print nothing but errors")
    return {o.name: o for o in S}


def run_phantom(comm, opts):
    from ..errors import InputError
    from ..parallel import print0

    folder, seed, scale = opts["output"], opts["seed"], opts["scale"]
    spacing, h = opts["spacing"], opts["truth_mesh_size"]
    E, nu, pressure = opts["E"], opts["poisson"], opts["pressure"]
    n_landmarks, noise, quiet = opts["landmarks"], opts["noise"], opts["quiet"]
    opts.check_used()
    if scale <= 0 or h <= 0 or len(spacing) != 3 or min(spacing) <= 0 or noise < 0 or n_landmarks < 0:
        raise InputError("-phantom_scale, -phantom_truth_mesh_size, -phantom_spacing (3 values) must be "
                         "> 0, -phantom_noise and -phantom_landmarks >= 0", collective=True)
    log = (lambda s: None) if quiet else (lambda s: print0(comm, s))
    make_phantom(comm, folder, seed=seed, scale=scale, spacing=spacing, h=h, E=E, poisson=nu,
                 pressure=pressure, n_landmarks=n_landmarks, noise=noise, log=log)


def make_phantom(comm, folder, seed=0, scale=1.0, spacing=(1.0, 1.0, 2.0), h=3.0, E=None, poisson=0.45,
                 pressure=None, n_landmarks=4, noise=8.0, log=print):
    """Collective: write a phantom case into `folder`; returns its truth (a dict) on every rank."""
    import json
    import os
    import time

    import numpy as np

    from .. import output
    from ..imaging.fields import transport_points
    from ..imaging.io import write_image
    from ..imaging.landmarks import write_landmarks
    from . import BONE, NAMES, Geometry, pelvis_mesh, simulate
    from .synth import grid, place_landmarks, render

    t0 = time.perf_counter()
    E = dict(E or {None: 10.0, 2: 30.0, 3: 5.0, 4: 5.0, 5: 1e3})
    pressure = dict(pressure or {3: 20.0, 4: 15.0})
    rng = np.random.default_rng(seed)
    geo = (Geometry() if seed == 0 else Geometry().jittered(rng)).scaled(scale)
    if seed:
        # another patient: other stiffness ratio and loads too
        E[2] = E.get(2, E.get(None)) * rng.uniform(0.6, 1.6)
        pressure = {k: v * rng.uniform(0.6, 1.4) for k, v in pressure.items()}
    mesh = pelvis_mesh(h, geo) if comm.rank == 0 else None
    log(f"phantom: seed {seed}: truth mesh {len(mesh.tets) if mesh else ''} tetrahedra (h = {h:g} mm)")
    U = simulate(comm, mesh, E, pressure, fixed_labels=(BONE,), fix_outer_boundary=True, poisson=poisson)
    truth = None
    if comm.rank == 0:
        half = np.array(geo.block) / 2 - 2.0 * scale
        template = grid(-half, half, spacing)
        marks = place_landmarks(mesh, n_landmarks, rng) if n_landmarks else np.zeros((0, 3))
        labels_m, image_m, _ = render(template, mesh, np.zeros_like(U), marks, seed, noise, deformed=False)
        labels_r, image_r, field = render(template, mesh, U, marks, seed, noise, deformed=True)
        marks_r, _ = transport_points(marks, mesh.points, mesh.tets, U)
        truth = dict(seed=seed, scale=scale, E={("default" if k is None else str(k)): v for k, v in E.items()},
                     pressure={str(k): v for k, v in pressure.items()}, poisson=poisson,
                     labels={str(k): v for k, v in NAMES.items()}, truth_tetrahedra=len(mesh.tets),
                     max_displacement_mm=float(np.abs(U).max()), geometry=geo.__dict__,
                     landmark_displacement_mm=np.linalg.norm(marks_r - marks, axis=1).tolist())
        os.makedirs(folder, exist_ok=True)
        with output.Staging(folder) as st:
            for img, name in ((labels_m, "moving_labels"), (image_m, "moving_image"),
                              (labels_r, "reference_labels"), (image_r, "reference_image"),
                              (field, "true_displacement")):
                write_image(img, st.path(name + ".nii.gz"))
            names = [f"calcification{i + 1}" for i in range(len(marks))]
            write_landmarks(st.path("landmarks_moving.csv"), marks, names)
            write_landmarks(st.path("landmarks_reference.csv"), marks_r, names)
            with open(st.path("truth.json"), "w") as fh:
                json.dump(truth, fh, indent=2, default=float)
        log(f"phantom: wrote {folder}/ (images {template.GetSize()} at {tuple(spacing)} mm, "
            f"{len(marks)} landmarks, max displacement {truth['max_displacement_mm']:.2f} mm) "
            f"in {time.perf_counter() - t0:.1f} s")
    comm.Barrier()
    return comm.bcast(truth, root=0)
