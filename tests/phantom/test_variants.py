"""The variants that move the anatomy by other loads than the registration's model (issue 31),
each doing what it says on a coarse truth mesh (the anatomy at scale 0.5, h = 4 mm)."""
import json
from dataclasses import replace

import numpy as np
import pytest

from taoreg.fem import boundary
from taoreg.parallel import world
from taoreg.phantom import BLADDER, PROSTATE, RECTUM, TISSUE, Geometry, pelvis_mesh
from taoreg.phantom.case import VARIANTS, Variant, make_phantom, patient, true_motion, volume_ratio
from taoreg.phantom.loads import DENSITY, STANDARD_GRAVITY, variant_loads
from taoreg.inverse.surfaces import organ_surface_nodes

SCALE = 0.5
NEW = ("rectum", "allthree", "probe", "boundary", "lunglike", "gravity")


@pytest.fixture(scope="module")
def coarse():
    geo = Geometry().scaled(SCALE)
    return geo, pelvis_mesh(4.0, geo)


def truth(coarse, var):
    geo, mesh = coarse
    _, E, pressure = patient(np.random.default_rng(0), 0, SCALE, None, None, var)
    U, loads = true_motion(world(), mesh, geo, var, E, pressure, var.poisson, SCALE)
    return U, loads, E, pressure


def prostate_mean(mesh, U):
    return U[np.unique(mesh.tets[mesh.regions == PROSTATE])].mean(axis=0)


def test_the_new_variants_are_listed_and_the_old_ones_have_no_other_loads(coarse):
    geo, mesh = coarse
    assert set(NEW) <= set(VARIANTS)
    for name, var in VARIANTS.items():
        json.dumps([getattr(var, f) for f in Variant.__dataclass_fields__ if f != "poisson"])
        if name not in NEW:
            assert var.prostate_scale == 0 and not var.organ_E
            assert variant_loads(mesh, geo, var, SCALE) == (None, None, {})


def test_rectum_loads_the_rectum_alone(coarse):
    geo, mesh = coarse
    _, _, pressure = patient(np.random.default_rng(0), 0, SCALE, None, None, VARIANTS["rectum"])
    assert pressure[BLADDER] == 0.0 and pressure[RECTUM] > 10.0
    F = boundary.pressure_forces(mesh, pressure, (TISSUE,))
    assert np.abs(F[organ_surface_nodes(mesh, BLADDER)[0]]).max() == 0.0
    assert np.abs(F[organ_surface_nodes(mesh, RECTUM)[0]]).max() > 0.0


def test_allthree_presses_the_prostate_too(coarse):
    var = VARIANTS["allthree"]
    U, _, _, pressure = truth(coarse, var)
    assert pressure[PROSTATE] == pytest.approx(var.prostate_scale * 10.0)  # a share of the others' (10 kPa)
    U0, _, _, _ = truth(coarse, replace(var, prostate_scale=0.0))  # the same, the prostate passive
    mesh = coarse[1]
    assert volume_ratio(mesh, U, PROSTATE) > volume_ratio(mesh, U0, PROSTATE) + 1e-3


def test_probe_pushes_a_disc_of_the_perineum_up(coarse):
    geo, mesh = coarse
    var = VARIANTS["probe"]
    F, _, record = variant_loads(mesh, geo, var, SCALE)
    face, radius, edge, p = var.probe
    probe = record["probe"]
    assert face == "inferior" and probe["radius_mm"] == radius * SCALE and probe["pressure_kPa"] == p
    loaded = np.abs(F).sum(axis=1) > 0
    bottom = geo.block_center[2] - geo.block[2] / 2
    r = np.linalg.norm(mesh.points[:, :2] - np.asarray(probe["centre_mm"][:2]), axis=1)
    # on the disc's faces (their nodes within an element, 4 mm, of its edge)
    assert np.allclose(mesh.points[loaded, 2], bottom) and r[loaded].max() < (radius + edge) * SCALE + 4.0
    # the resultant: p times the weight's integral over the disc, pushing into the body (+z)
    a, e = radius * SCALE, edge * SCALE
    t = np.linspace(0.0, 1.0, 2001)
    area = np.pi * a ** 2 + np.trapz(np.cos(0.5 * np.pi * t) ** 2 * 2 * np.pi * (a + e * t) * e, t)
    total = F.sum(axis=0)
    assert total[2] == pytest.approx(p * area, rel=0.05) and np.hypot(*total[:2]) < 1e-6 * total[2]
    U, loads, _, _ = truth(coarse, var)
    assert loads == record and U[np.argmin(r + 1e3 * (mesh.points[:, 2] > bottom + 1e-6)), 2] > 1.0


def test_boundary_lifts_the_pelvic_floor_by_exactly_the_prescribed_bump(coarse, tmp_path):
    geo, mesh = coarse
    var = VARIANTS["boundary"]
    (nodes, values), record = variant_loads(mesh, geo, var, SCALE)[1:]
    (face, amplitude, radius), = var.moved_faces
    bottom = geo.block_center[2] - geo.block[2] / 2
    assert record["moved_faces"][0]["amplitude_mm"] == amplitude * SCALE and len(nodes) > 20
    assert np.allclose(mesh.points[nodes, 2], bottom) and np.all(values[:, :2] == 0.0)
    assert 0.0 <= values[:, 2].min() and values[:, 2].max() == pytest.approx(amplitude * SCALE, rel=0.05)
    # the case, made as the comparison makes it: the truth takes the bump exactly
    t = make_phantom(world(), str(tmp_path / "case"), scale=SCALE, spacing=(2.0, 2.0, 2.0), h=4.0, n_landmarks=2,
                     variant="boundary", log=lambda s: None)
    assert t["loads"] == record and t["prostate"]["displacement_max_mm"] > 1.0
    assert json.load(open(tmp_path / "case" / "truth.json"))["loads"]["moved_faces"][0]["face"] == "inferior"
    U, _, _, _ = truth(coarse, var)
    assert np.abs(U[nodes] - values).max() < 1e-12
    assert prostate_mean(mesh, U)[2] > 0.5  # lifted


def test_lunglike_moves_soft_organs_by_two_faces(coarse):
    geo, mesh = coarse
    var = VARIANTS["lunglike"]
    U, loads, E, pressure = truth(coarse, var)
    assert E[BLADDER] == E[RECTUM] == pytest.approx(0.25 * E[None]) and not any(pressure.values())
    assert [m["face"] for m in loads["moved_faces"]] == ["inferior", "posterior"]
    nodes, values = variant_loads(mesh, geo, var, SCALE)[1]
    assert np.abs(U[nodes] - values).max() < 1e-12
    mean = prostate_mean(mesh, U)
    assert mean[2] > 0.5 and mean[1] < -0.2  # up and forward, as the faces push


def test_gravity_pulls_the_body_its_way(coarse):
    geo, mesh = coarse
    var = VARIANTS["gravity"]
    F, _, record = variant_loads(mesh, geo, var, SCALE)
    b = DENSITY * STANDARD_GRAVITY * np.asarray(var.gravity)
    volume = float(np.prod(geo.block))
    assert np.allclose(record["gravity"]["body_force_mN_per_mm3"], b)
    assert F.sum(axis=0) == pytest.approx(b * volume, rel=1e-9, abs=1e-9)
    U, _, _, _ = truth(coarse, var)
    mean, g = prostate_mean(mesh, U), np.asarray(var.gravity)
    assert mean @ g / (np.linalg.norm(mean) * np.linalg.norm(g)) > 0.9
