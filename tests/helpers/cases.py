"""Registration cases from the phantom: reference surfaces from the forward model on a finer
mesh than the moving one (no inverse crime), as files the command line reads."""
import json
import os

import meshio

from taoreg import phantom as P
from taoreg.inverse import surfaces
from taoreg.parallel import world

NAMES = "1:tissue,2:prostate,3:bladder,4:rectum,5:bone"
GEOMETRY = P.Geometry().scaled(0.6)  # prostate radii 12 x 9 x 10 mm
TRUE_E = {P.TISSUE: 10.0, P.PROSTATE: 30.0, P.BLADDER: 5.0, P.RECTUM: 5.0, P.BONE: 1e3}


def make_case(folder, h_truth, h_moving, pressures, poisson=0.45):
    """Reference surfaces from the forward model on a finer mesh than the moving one; the
    arguments register it with the seed's nodal loads (the alternating phases and the
    resumable state the tests of the optimizer follow), a later -taoreg_loads overrides.
    poisson: the truth's Poisson ratio (one, or a labelmap)."""
    os.makedirs(folder, exist_ok=True)
    fine = P.pelvis_mesh(h_truth, GEOMETRY)
    U = P.simulate(world(), fine, TRUE_E, pressures, poisson=poisson)
    moved = P.deformed(fine, U)
    refs = []
    for label in (P.PROSTATE, P.BLADDER, P.RECTUM):
        s = surfaces.boundary_surface(moved, label)
        path = os.path.join(folder, f"ref_{label}.stl")
        meshio.write(path, meshio.Mesh(s.vertices, [("triangle", s.triangles)]))
        refs.append(f"{label}:{path}")
    P.pelvis_mesh(h_moving, GEOMETRY, path=os.path.join(folder, "moving.msh"))
    return ["-taoreg_moving_mesh", os.path.join(folder, "moving.msh"),
            "-taoreg_reference_surfaces", ",".join(refs), "-taoreg_fixed_labels", "5",
            "-taoreg_fix_outer_boundary", "-taoreg_label_names", NAMES, "-taoreg_loads", "nodal"]


def summary(folder):
    with open(os.path.join(folder, "summary.json")) as fh:
        return json.load(fh)


def finished(r, folder):
    """The summary of a registration that ran to its end: exit status 0, or 4 when its map
    inverts elements (written, flagged not physically valid); an AssertionError otherwise."""
    assert r.returncode in (0, 4), r.stderr[-3000:]
    s = summary(folder)
    assert r.returncode == (4 if s["inverted_elements"] else 0) and s["physically_valid"] == (r.returncode == 0)
    return s


DIRECT1 = ["-elast_ksp_type", "preonly", "-elast_pc_type", "cholesky",
           "-elast_pc_factor_mat_solver_type", "mumps", "-prescribed_ksp_type", "preonly",
           "-prescribed_pc_type", "cholesky", "-prescribed_pc_factor_mat_solver_type", "mumps"]
