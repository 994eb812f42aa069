"""The metrics of one method's displacement field on one case (a dict of taoreg.compare.cases):
landmark errors, the dense error inside the prostate, Dice and surface distances of the
organs after warping the moving labels, and the field's Jacobians (taoreg.imaging.metrics).
Fields in ITK's convention on the reference grid, mm.
"""
ORGANS = (2, 3, 4)  # the prostate, the bladder, the rectum: their Dice and surface distances


def evaluate(field, case):
    """Every metric of one method's field on one case (a dict of loaded images and points)."""
    from ..imaging import metrics

    out = {}
    errors = metrics.landmark_errors(field, case["landmarks_reference"], case["landmarks_moving"])
    out["landmark_errors_mm"] = [float(e) for e in errors]
    dense = metrics.dense_error(field, case["true_field"], case["prostate_mask"])
    out["dense_prostate_mean_mm"], out["dense_prostate_max_mm"] = dense["mean"], dense["max"]
    warped = metrics.warp_labels(case["moving_labels"], field)
    for organ in ORGANS:
        sd = metrics.surface_distances(warped, case["reference_labels"], organ)
        out[f"dice_{organ}"] = metrics.dice(warped, case["reference_labels"], organ)
        out[f"surface_mean_mm_{organ}"], out[f"surface_p95_mm_{organ}"] = sd["mean"], sd["p95"]
    jac = metrics.jacobian_stats(field)
    out["min_jacobian"], out["folded_fraction"] = jac["min_det"], jac["folded_fraction"]
    return out
