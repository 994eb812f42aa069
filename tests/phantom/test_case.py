"""The phantom cases' variants: what each changes in the truth (cheap checks; the cases
themselves are made by the comparison's tests and benchmarks)."""
import numpy as np
import pytest

from taoreg.phantom import BLADDER, RECTUM
from taoreg.errors import InputError
from taoreg.phantom import Geometry
from taoreg.phantom.case import VARIANTS, full_bladder, patient, volume_ratio
from tests.helpers.meshes import box_mesh


def test_the_large_motion_variant_is_a_neohookean_truth_with_its_own_pressures():
    large, clean = VARIANTS["large"], VARIANTS["clean"]
    assert large.material == "neohookean" and clean.material == "linear"
    _, _, p_clean = patient(np.random.default_rng(1), 1, 1.0, None, None, clean)
    _, _, p_large = patient(np.random.default_rng(1), 1, 1.0, None, None, large)
    assert p_large[BLADDER] == pytest.approx(large.bladder_scale * p_clean[BLADDER])
    assert p_large[RECTUM] == pytest.approx(large.rectal_scale * p_clean[RECTUM])
    small = VARIANTS["small"]  # small strain: a linear truth at a fraction of the pressures
    _, _, p_small = patient(np.random.default_rng(1), 1, 1.0, None, None, small)
    assert small.material == "linear" and p_small[BLADDER] < 0.5 * p_clean[BLADDER]


def test_volume_ratio_of_a_uniform_stretch():
    mesh = box_mesh((2, 2, 2), (2.0, 2.0, 2.0), regions=lambda c: np.where(c[:, 0] < 1.0, BLADDER, 1))
    U = 0.1 * mesh.points  # x -> 1.1 x
    assert volume_ratio(mesh, U, BLADDER) == pytest.approx(1.1 ** 3, rel=1e-12)
    assert volume_ratio(mesh, np.zeros_like(U), BLADDER) == pytest.approx(1.0)


def test_a_full_bladder_stays_on_the_prostate_and_inside_the_images():
    geo = Geometry().scaled(2.0)
    g = full_bladder(geo, 44.0, 2.0)
    top = geo.prostate_center[2] + geo.prostate_radii[2]
    assert g.bladder_radius == 44.0 and g.bladder_center[2] - g.bladder_radius == pytest.approx(top - 8.0)
    assert g.bladder_center[:2] == geo.bladder_center[:2] and geo.bladder_radius == 36.0  # the input kept
    with pytest.raises(InputError, match="bladder_radius 60 mm: the bladder would not fit"):
        full_bladder(geo, 60.0, 2.0)
