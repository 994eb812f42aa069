"""The comparison's tests share one tiny phantom case (made once per session, whichever workers
run the files)."""
import numpy as np
import pytest
import SimpleITK as sitk

from taoreg import compare
from taoreg.parallel import world
from taoreg.phantom.case import make_phantom
from tests.helpers.once import made_once


@pytest.fixture(scope="package")
def case(tmp_path_factory):
    folder = made_once(tmp_path_factory, "compare-case", lambda f: make_phantom(
        world(), str(f), seed=0, scale=0.5, spacing=(1.5, 1.5, 2.0), h=3.0, n_landmarks=2, log=lambda s: None))
    c = compare.load_case(str(folder))
    # landmarks exactly at reference voxel centres inside the prostate, where the true field is
    # known without interpolation: their moving positions are y + D_true(y)
    labels = sitk.GetArrayFromImage(c["reference_labels"])
    field = sitk.GetArrayFromImage(c["true_field"])
    z, y, x = np.nonzero(labels == compare.PROSTATE)
    pick = np.linspace(0, len(x) - 1, 5).astype(int)
    ref = np.array([c["reference_labels"].TransformIndexToPhysicalPoint((int(x[i]), int(y[i]), int(z[i])))
                    for i in pick])
    c["landmarks_reference"] = ref
    c["landmarks_moving"] = ref + field[z[pick], y[pick], x[pick]]
    return c
