"""Shared helpers of the accel tests: which backends run here, and how results are compared."""

import numpy as np

from hetslam.accel import backend_unavailable_reason, fpga_backend

fpga_backend.configure(emulate=True)  # no FPGA here: the FPGA variant runs on PoCL, its emulator

DEVICE_BACKENDS = [b for b in ("opencl", "fpga", "cuda") if backend_unavailable_reason(b) is None]


def assert_same_ransac(ref, got, n):
    """The issue's agreement rule: same model and best iterations, scores within 1e-3 relative,
    inlier masks differing in at most 0.1 % of the matches."""
    assert got.model == ref.model
    assert got.best_iter_h == ref.best_iter_h and got.best_iter_f == ref.best_iter_f
    for a, b in ((ref.scores_h, got.scores_h), (ref.scores_f, got.scores_f)):
        np.testing.assert_allclose(b, a, rtol=1e-3, atol=1e-6 * max(1.0, a.max()))
    assert abs(got.rh - ref.rh) <= 1e-3 * ref.rh + 1e-9
    assert (got.inliers_h != ref.inliers_h).sum() <= 0.001 * n
    assert (got.inliers_f != ref.inliers_f).sum() <= 0.001 * n
