"""The chain from label images on 1 and 2 ranks, with every data term: the same answer."""
import json

import numpy as np
import pytest

from taoreg.imaging.landmarks import read_landmarks, write_landmarks
from tests.helpers.cases import finished
from tests.helpers.cli import run_taoreg
from tests.helpers.phantoms import base


def test_label_images_one_and_two_ranks(phantom, tmp_path):
    """The whole chain from label images on 2 ranks (rank 0 alone reads the inputs) gives
    what 1 rank gives, to solver tolerance, with the image term and two landmark pairs in
    the objective (their voxels and points split over the ranks)."""
    mov, _ = read_landmarks(str(phantom / "landmarks_moving.csv"))
    ref, _ = read_landmarks(str(phantom / "landmarks_reference.csv"))
    write_landmarks(str(tmp_path / "pm.csv"), mov[:2])
    write_landmarks(str(tmp_path / "pr.csv"), ref[:2])
    args = ["-taoreg_landmarks", str(phantom / "landmarks_moving.csv"), "-taoreg_mesh_size", "4",
            "-taoreg_alternate_cycles", "1", "-taoreg_report", "0",
            "-taoreg_moving_image", str(phantom / "moving_image.nii.gz"),
            "-taoreg_reference_image", str(phantom / "reference_image.nii.gz"),
            "-taoreg_landmark_pairs", f"{tmp_path / 'pm.csv'},{tmp_path / 'pr.csv'}"]
    r1 = run_taoreg(base(phantom, tmp_path / "one") + args)
    finished(r1, tmp_path / "one")
    r2 = run_taoreg(base(phantom, tmp_path / "two") + args, ranks=2, timeout=300)
    finished(r2, tmp_path / "two")
    s1, s2 = (json.loads((tmp_path / d / "summary.json").read_text()) for d in ("one", "two"))
    assert s2["ranks"] == 2
    assert s2["objective"] == pytest.approx(s1["objective"], rel=1e-4)
    for k in s1["E"]:
        assert s2["E"][k] == pytest.approx(s1["E"][k], rel=1e-4)
    a, _ = read_landmarks(str(tmp_path / "one" / "landmarks.csv"))
    b, _ = read_landmarks(str(tmp_path / "two" / "landmarks.csv"))
    assert np.abs(a - b).max() < 1e-3  # mm
    terms = s1["objective_terms"]
    assert set(terms) == {"surface", "image", "landmark_pairs"} and terms["image"] > 0
    assert s2["objective_terms"]["image"] == pytest.approx(terms["image"], rel=1e-4)
    # the pairs were fitted: each now far closer than the identity left it
    assert np.all(np.array(s1["landmark_pair_distances_mm"]) < 0.3 * np.linalg.norm(mov[:2] - ref[:2], axis=1))
