"""The loads and supports of the phantom's variants beyond the organs' wall pressures (rank 0):
a probe's pressure on a disc of the body's outer surface (probe_forces), displacements
prescribed on patches of the block's faces (face_motion), and gravity, a body force on all
of the body (gravity_forces).  Each returns, with its nodal arrays, a record of what it did
for truth.json.

LPS mm: x to the patient's left, y posterior, z superior; the block's faces are named by
the side they face (FACES).  Pressures in kPa, forces in mN, body forces in mN/mm^3
(rho g: rho in kg/mm^3, g in mm/s^2).  A patch is centred where the prostate's centre
projects onto the face, and its edge is smooth: a weight cos^2 falling from 1 to 0 over
`edge` mm beyond `radius` mm (patch_weight).
"""
import numpy as np

from ..fem import boundary
from .anatomy import BONE, TISSUE

# face: (axis, side): the face of the block at the low (-1) or high (+1) end of that axis
FACES = {"right": (0, -1), "left": (0, 1), "anterior": (1, -1), "posterior": (1, 1),
         "inferior": (2, -1), "superior": (2, 1)}
DENSITY = 1e-6  # kg/mm^3: soft tissue's, about water's
STANDARD_GRAVITY = 9810.0  # mm/s^2


def patch_weight(r, radius, edge):
    """1 within `radius` of the centre, falling as cos^2 to 0 at radius + edge (mm), and 0
    (exactly) beyond."""
    t = np.clip((np.asarray(r, dtype=np.float64) - radius) / edge, 0.0, 1.0)
    return np.where(t < 1.0, np.cos(0.5 * np.pi * t) ** 2, 0.0)


def face_frame(geo, face):
    """The face's axis, its coordinate (mm), its inward unit normal and its patches' centre:
    the prostate's centre projected onto it."""
    axis, side = FACES[face]
    at = geo.block_center[axis] + side * geo.block[axis] / 2
    inward = np.zeros(3)
    inward[axis] = -side
    centre = np.array(geo.prostate_center, dtype=np.float64)
    centre[axis] = at
    return axis, at, inward, centre


def on_face(points, axis, at, geo):
    """Bool per point: on the block's face at coordinate `at` of `axis`."""
    return np.abs(points[:, axis] - at) <= 1e-6 * max(geo.block)


def probe_forces(mesh, geo, probe):
    """The nodal forces (n, 3) of a probe pressed onto the body's outer surface, and their
    record.  probe: (face, radius, edge, pressure): a pressure (kPa) pushing into the body
    on a disc of that face (patch_weight)."""
    face, radius, edge, pressure = probe
    axis, at, _, centre = face_frame(geo, face)

    def profile(label, points):
        w = patch_weight(np.linalg.norm(points - centre, axis=1), radius, edge)
        return np.where(on_face(points, axis, at, geo), w, 0.0)

    # boundary.pressure_forces' pressure points out of the region: the probe's pushes in
    F = boundary.pressure_forces(mesh, {TISSUE: -float(pressure)}, against=(-1,), profile=profile)
    return F, dict(face=face, centre_mm=centre.tolist(), radius_mm=radius, edge_mm=edge, pressure_kPa=pressure,
                   force_mN=float(np.linalg.norm(F.sum(axis=0))))


def face_motion(mesh, geo, moves):
    """Displacements prescribed on patches of the block's faces, as (nodes, values) for
    fem.simulation.simulate, and their record.  moves: (face, amplitude, radius) each: the
    face's nodes within `radius` mm of its centre move along its inward normal by amplitude
    (mm) times a smooth bump, cos^2(pi r / (2 radius)); the bone's nodes are left to it."""
    bone = boundary.region_nodes(mesh, (BONE,))
    outer = boundary.outer_boundary_nodes(mesh) & ~bone
    D = np.zeros_like(mesh.points)
    held = np.zeros(len(mesh.points), dtype=bool)
    record = []
    for face, amplitude, radius in moves:
        axis, at, inward, centre = face_frame(geo, face)
        r = np.linalg.norm(mesh.points - centre, axis=1)
        nodes = outer & on_face(mesh.points, axis, at, geo) & (r < radius)
        D[nodes] += amplitude * patch_weight(r[nodes], 0.0, radius)[:, None] * inward
        held |= nodes
        record.append(dict(face=face, amplitude_mm=amplitude, radius_mm=radius, centre_mm=centre.tolist(),
                           direction=inward.tolist(), nodes=int(nodes.sum())))
    nodes = np.flatnonzero(held)
    return (nodes, D[nodes]), record


def gravity_forces(mesh, g):
    """The nodal forces (n, 3) of gravity g (3,) (in standard gravities) on all of the body,
    of density DENSITY, and their record."""
    b = DENSITY * STANDARD_GRAVITY * np.asarray(g, dtype=np.float64)
    F = boundary.body_forces(mesh, b)
    return F, dict(g_standard=list(map(float, g)), density_kg_per_mm3=DENSITY, body_force_mN_per_mm3=b.tolist(),
                   force_mN=float(np.linalg.norm(F.sum(axis=0))))


def variant_loads(mesh, geo, variant, scale=1.0):
    """Rank 0: the variant's nodal forces beyond the wall pressures ((n, 3) or None), its
    prescribed displacements ((nodes, values) or None) and the record of both (a dict).
    The lengths of its probe and moved faces scale with the anatomy (scale), so that the
    strains do not; pressures and gravity do not."""
    forces, prescribed, record = None, None, {}
    if variant.probe is not None:
        face, radius, edge, pressure = variant.probe
        forces, record["probe"] = probe_forces(mesh, geo, (face, radius * scale, edge * scale, pressure))
    if variant.gravity is not None:
        F, record["gravity"] = gravity_forces(mesh, variant.gravity)
        forces = F if forces is None else forces + F
    if variant.moved_faces:
        moves = [(face, amplitude * scale, radius * scale) for face, amplitude, radius in variant.moved_faces]
        prescribed, record["moved_faces"] = face_motion(mesh, geo, moves)
    return forces, prescribed, record
