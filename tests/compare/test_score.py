"""taoreg.compare.score: the metrics of a field on the tiny phantom case (conftest's case)."""
import numpy as np
import pytest

from taoreg import compare


def test_identity_error_is_the_true_displacement(case):
    from taoreg.compare import baselines

    field, _ = baselines.identity(case["reference_image"])
    m = compare.evaluate(field, case)
    truth = np.linalg.norm(case["landmarks_moving"] - case["landmarks_reference"], axis=1)
    assert truth.max() > 0.05  # the prostate moved
    assert np.allclose(m["landmark_errors_mm"], truth, atol=1e-9)
    assert m["min_jacobian"] == pytest.approx(1.0) and m["folded_fraction"] == 0.0


def test_exact_field_scores_zero(case):
    m = compare.evaluate(case["true_field"], case)
    assert max(m["landmark_errors_mm"]) < 1e-9
    assert m["dense_prostate_mean_mm"] < 1e-12 and m["dense_prostate_max_mm"] < 1e-12
