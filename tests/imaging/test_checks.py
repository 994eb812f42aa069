"""Roles and inputs that cannot be silently wrong (issue 32): an automatic tissue where label 0
is the body, loads named on the tissue or a fixed label; on small arrays, no meshing."""
import numpy as np
import pytest
import SimpleITK as sitk

from taoreg.errors import InputError
from taoreg.imaging import checks
from taoreg.imaging.inputs import RegistrationInputs
from taoreg.imaging.pipeline import organs_and_tissue, read_inputs
from taoreg.inverse.roles import label_roles
from taoreg.inverse.settings import RegistrationSettings
from taoreg.mesh.labels import MeshingSettings

NAMES = {2: "prostate", 3: "bladder", 4: "rectum"}


def pelvis(body, air=0):
    """[z, y, x] labels: a bladder (3), a prostate (2) and a larger rectum (4) in `body`,
    with `air` voxels of label 0 around the body along x and y."""
    a = np.full((12, 20, 20), body, np.int32)
    a[3:9, 4:9, 5:15] = 3
    a[3:9, 9:12, 7:13] = 2
    a[2:10, 12:19, 3:17] = 4
    return np.pad(a, ((0, 0), (air, air), (air, air)))


def test_an_automatic_tissue_is_refused_where_label_0_is_the_body():
    """0 body, 2 prostate, 3 bladder, 4 rectum: the rule took the rectum (the largest label
    but 0) as the tissue without a word.  Refused, saying -taoreg_tissue_label 0; label 0 as
    air around a body label, or as the tissue when named, passes."""
    s = RegistrationSettings(label_names=NAMES)
    a = pelvis(0)
    for settings in (s, s.replace(organs=(2, 3))):
        with pytest.raises(InputError) as e:
            organs_and_tissue(a, a, settings, "m.nii.gz", "r.nii.gz", (1.0, 1.0, 2.0))
        assert e.value.marked == ("m.nii.gz: the automatic tissue would be label 4 (rectum), but label 0 is larger "
                                  "(3608 voxels against 784) and surrounds the organs (87% of their outer faces "
                                  "against 13%): if label 0 is the body, set `tissue_label` 0 (or `tissue_label` 4 "
                                  "to keep label 4 (rectum) as the tissue)")
    assert organs_and_tissue(a, a, s.replace(tissue_label=0), "m", "r", (1.0, 1.0, 2.0)) == ([2, 3, 4], 0)
    b = pelvis(1, air=10)  # label 0 the larger, but the organs are in the body
    assert (b == 0).sum() > (b == 1).sum()
    assert organs_and_tissue(b, b, s, "m", "r", (1.0, 1.0, 2.0)) == ([2, 3, 4], 1)
    assert checks.bordering(np.array([0, 2, 2, 1, 1]), None, [2]) == {0: 1.0, 1: 1.0}


def test_force_labels_naming_the_tissue_or_a_fixed_label_are_refused():
    sizes = {1: 100.0, 2: 10.0, 3: 10.0, 5: 5.0}
    for force, says in (((2, 5), "`force_labels` names 5, a fixed label (`fixed_labels`): its nodes do not move"),
                        ((1, 2), "`force_labels` names 1 (tissue), the tissue (`tissue_label`), whose E0 fixes")):
        with pytest.raises(InputError) as e:
            label_roles(sizes, [2, 3], (5,), force_labels=force, names={1: "tissue"})
        assert e.value.marked.startswith(says)
    assert label_roles(sizes, [2, 3], (5,), force_labels=(3,)).force == (3,)
    assert label_roles(sizes, [2, 3], (5,)).force == (2, 3)  # by default, the organs
    labels = sitk.GetImageFromArray(pelvis(1))  # from label images, before the meshing
    with pytest.raises(InputError, match="^force_labels names 1, the tissue"):
        read_inputs(RegistrationInputs(labels, labels), RegistrationSettings().replace(force_labels=(1, 2)),
                    MeshingSettings())

