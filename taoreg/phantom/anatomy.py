"""The phantom's anatomy and its mesh: a pelvis-like gmsh model of a tissue block, a fixed
bone, the prostate, the bladder and the rectum (their labels, the Geometry of their sizes
and positions, the volumes fragmented so that the interfaces conform), meshed with
tetrahedra.

Coordinates in mm, ITK's LPS convention: x to the patient's left, y posterior, z superior.
The prostate (an ellipsoid) sits between the bladder above it (a sphere) and the rectum
behind it (a cylinder along z); both touch the prostate, sharing a conforming interface.
The pubic bone is a bar in front and below, with two side walls.  The prostate may have a
central zone of its own (region CENTRAL, drawn as the prostate in the images), to give it
another stiffness.  Rank 0 (gmsh).
"""
from dataclasses import dataclass

import numpy as np

from ..mesh import cad

TISSUE, PROSTATE, BLADDER, RECTUM, BONE, CENTRAL = 1, 2, 3, 4, 5, 6
NAMES = {TISSUE: "tissue", PROSTATE: "prostate", BLADDER: "bladder", RECTUM: "rectum", BONE: "bone"}
# the label each region is drawn with in the images: the central zone is part of the prostate
IMAGE_LABEL = {CENTRAL: PROSTATE}


@dataclass
class Geometry:
    """The phantom's anatomy (mm): sizes and positions of the tissue block, the organs and the bone."""

    block: tuple = (100.0, 110.0, 120.0)  # extent of the tissue block, centred at block_center
    # the block reaches 25 mm behind the rectum, so that the inflated rectum stays well inside
    # the images (which cut the block 2 mm inside its faces, as a CT's field of view cuts the body)
    block_center: tuple = (0.0, 10.0, 0.0)
    prostate_radii: tuple = (20.0, 15.0, 16.0)
    prostate_center: tuple = (0.0, 0.0, 0.0)
    bladder_radius: float = 18.0
    bladder_center: tuple = (0.0, -8.0, 30.0)  # overlaps the prostate: they share an interface
    rectum_radius: float = 13.0
    rectum_axis: tuple = (0.0, 25.0)  # (x, y) of the axis, along z; overlaps the prostate
    rectum_z: tuple = (-45.0, 35.0)  # z extent of the rectum, its rounded ends included
    pubis_radius: float = 9.0
    pubis_axis: tuple = (-33.0, -10.0)  # (y, z) of the bar, along x
    pubis_half_length: float = 32.0
    side_walls_x: tuple = (40.0, 47.0)  # |x| range of the two side walls
    side_walls_yz: tuple = ((-30.0, 25.0), (-40.0, 5.0))
    central_zone: float = 0.0  # size of the prostate's central zone relative to the prostate (0: none)

    def scaled(self, s):
        """The same anatomy scaled by s (about the origin)."""
        g = Geometry(**{k: v for k, v in self.__dict__.items()})
        for k in ("block", "block_center", "prostate_radii", "prostate_center", "bladder_center", "rectum_axis",
                  "rectum_z", "pubis_axis", "side_walls_x"):
            setattr(g, k, tuple(np.multiply(getattr(self, k), s)))
        for k in ("bladder_radius", "rectum_radius", "pubis_radius", "pubis_half_length"):
            setattr(g, k, getattr(self, k) * s)
        g.side_walls_yz = tuple(tuple(np.multiply(r, s)) for r in self.side_walls_yz)
        return g

    def jittered(self, rng, amount=0.08):
        """Another patient: organ sizes and positions varied by about `amount` (relative)."""
        g = self.scaled(1.0)
        f = lambda: 1.0 + amount * rng.uniform(-1, 1)  # noqa: E731
        g.prostate_radii = tuple(r * f() for r in self.prostate_radii)
        g.bladder_radius = self.bladder_radius * f()
        g.rectum_radius = self.rectum_radius * f()
        # keep the contacts: the bladder sits on the prostate, the rectum against its back
        top = g.prostate_center[2] + g.prostate_radii[2]
        g.bladder_center = (self.bladder_center[0] + 2 * rng.uniform(-1, 1), self.bladder_center[1],
                            top + g.bladder_radius - 4.0)
        back = g.prostate_center[1] + g.prostate_radii[1]
        g.rectum_axis = (self.rectum_axis[0] + 2 * rng.uniform(-1, 1), back + g.rectum_radius - 3.0)
        return g


def build(g, geometry):
    """Add the phantom's volumes to the gmsh model `g`, fragmented so that all interfaces conform,
    with one physical volume per label."""
    occ = g.model.occ
    geo = geometry
    bx, by, bz = geo.block
    cx, cy, cz = geo.block_center
    block = occ.addBox(cx - bx / 2, cy - by / 2, cz - bz / 2, bx, by, bz)
    prostate = occ.addSphere(*geo.prostate_center, 1.0)
    rx, ry, rz = geo.prostate_radii
    occ.dilate([(3, prostate)], *geo.prostate_center, rx, ry, rz)
    bladder = occ.addSphere(*geo.bladder_center, geo.bladder_radius)
    ax, ay = geo.rectum_axis
    z0, z1 = geo.rectum_z
    # a capsule: rounded ends, as a bowel's; a flat cap's rim would be a stress singularity
    r = geo.rectum_radius
    tube = occ.addCylinder(ax, ay, z0 + r, 0, 0, z1 - z0 - 2 * r, r)
    ends = [occ.addSphere(ax, ay, z, r) for z in (z0 + r, z1 - r)]
    (rectum_dimtag, *_), _ = occ.fuse([(3, tube)], [(3, e) for e in ends])
    rectum = rectum_dimtag[1]
    py, pz = geo.pubis_axis
    L = geo.pubis_half_length
    pubis = occ.addCylinder(-L, py, pz, 2 * L, 0, 0, geo.pubis_radius)
    (y0, y1), (w0, w1) = geo.side_walls_yz
    a, b = geo.side_walls_x
    walls = [occ.addBox(s * a if s > 0 else -b, y0, w0, b - a, y1 - y0, w1 - w0) for s in (1, -1)]
    tools = [prostate, bladder, rectum, pubis] + walls
    if geo.central_zone > 0:
        central = occ.addSphere(*geo.prostate_center, 1.0)
        c = geo.central_zone
        occ.dilate([(3, central)], *geo.prostate_center, c * rx, c * ry, c * rz)
        tools.append(central)
    _, children = occ.fragment([(3, block)], [(3, t) for t in tools])
    occ.synchronize()
    # children[i] are the pieces of input i; a piece shared by two inputs goes to the first
    # in this priority order (bone before organs, the central zone before the prostate, the
    # prostate before its neighbours).
    owner = {}
    order = [(4, BONE), (5, BONE), (6, BONE), (7, CENTRAL), (1, PROSTATE), (2, BLADDER), (3, RECTUM), (0, TISSUE)]
    for i, label in order:
        for dim, tag in (children[i] if i < len(children) else ()):
            if dim == 3 and tag not in owner:
                owner[tag] = label
    for label in (TISSUE, PROSTATE, BLADDER, RECTUM, BONE, CENTRAL):
        tags = sorted(t for t, l in owner.items() if l == label)
        if tags:
            g.model.addPhysicalGroup(3, tags, label)
            g.model.setPhysicalName(3, label, NAMES.get(label, "central zone"))


def pelvis_mesh(h, geometry=None, path=None):
    """The phantom meshed with element size h (mm); optionally saved as gmsh .msh."""
    geometry = geometry or Geometry()
    with cad.session("pelvis") as g:
        build(g, geometry)
        cad.mesh_volumes(g, h)
        if path:
            g.option.setNumber("Mesh.MshFileVersion", 4.1)
            g.write(path)
        return cad.tetmesh(g, source=path or f"pelvis phantom h={h:g}")
