"""Shared helpers of the accel tests: which backends run here, and how results are compared."""

import numpy as np
import pytest

from hetslam.accel import fpga_backend

fpga_backend.configure(emulate=True)  # no FPGA here: the FPGA variant runs on PoCL, its emulator

# Every device backend is a parameter, whether or not it has a device here: one that has none
# skips with the reason at set-up (conftest's needs_backend marker), or fails under HETSLAM_REQUIRE,
# instead of vanishing from the parameter list.
DEVICE_BACKENDS = [pytest.param(b, marks=pytest.mark.needs_backend(b), id=b) for b in ("opencl", "fpga", "cuda")]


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
