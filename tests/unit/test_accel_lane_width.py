"""The hypotheses lane width, chosen per device at set-up by measurement (opencl_runtime.hypothesis_lanes):
every width it may choose gives the same ransac_hf results, and the choice is made once per device."""

import numpy as np
import pytest

from hetslam.accel import RansacJob, backend_unavailable_reason, sample_sets
from hetslam.accel.scenes import two_view_scene

pytestmark = pytest.mark.skipif(backend_unavailable_reason("opencl") is not None, reason="no OpenCL device")

FIELDS = ("scores_h", "scores_f", "counts_h", "counts_f", "inliers_h", "inliers_f", "H21", "F21")


def test_lane_width_is_measured_once_per_device():
    from hetslam.accel import opencl_backend
    from hetslam.accel.opencl_runtime import hypothesis_lanes, lane_candidates

    runner = opencl_backend.get_runner()
    cands = lane_candidates(runner.device)
    if len(cands) == 1:
        pytest.skip(f"{runner.caps.name} has one lane width ({cands[0]}): nothing to measure")
    assert cands[0] == 1 and int(runner.device.native_vector_width_double) in cands
    choice = runner.lane_choice
    assert choice is not None and runner.hyp_lanes == choice.lanes
    assert set(choice.kernel_ms) == set(cands) and all(t > 0 for t in choice.kernel_ms.values())
    assert choice.kernel_ms[choice.lanes] == min(choice.kernel_ms.values())
    assert hypothesis_lanes(runner.device) is choice  # cached: a second runner costs no measurement


def test_every_lane_width_gives_the_same_ransac():
    """Widths 2..16 run the same per-lane arithmetic: bitwise the same results (NaN models where no
    hypothesis is valid included); the scalar kernel the same choices, counts and masks, and scores
    within 1e-9."""
    from hetslam.accel import opencl_backend
    from hetslam.accel.opencl_runtime import DeviceRunner, lane_candidates

    base = opencl_backend.get_runner()
    widths = lane_candidates(base.device)
    if len(widths) == 1:
        pytest.skip(f"{base.caps.name} runs only the scalar hypotheses kernel")
    runners = {w: base if w == base.hyp_lanes else DeviceRunner(base.device, base.caps, hyp_lanes=w) for w in widths}
    x1, x2, _ = two_view_scene(600, planar=0.5, outliers=0.3, noise_px=1.0, seed=41)
    sets = sample_sets(600, 23, seed=4)
    sets[7] = sets[3]
    jobs = [RansacJob(x1, x2, iterations=it, sigma=1.0, seed=it) for it in (1, 15, 17, 200)]
    jobs.append(RansacJob(x1, x2, iterations=23, sample_sets=sets))
    for job in jobs:
        out = {w: r.ransac(job) for w, r in runners.items()}
        ref = out[widths[-1]]
        for w, res in out.items():
            assert (res.model, res.best_iter_h, res.best_iter_f) == (ref.model, ref.best_iter_h, ref.best_iter_f), w
            for name in FIELDS:
                a, b = getattr(res, name), getattr(ref, name)
                if w == 1 and name in ("H21", "F21"):  # the scalar F by elimination: the same model up to
                    continue  # sign and ~eps cond(A)^2 (test_accel_device_math checks both against the SVD)
                if w == 1 and name.startswith("scores"):
                    np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9, err_msg=f"{name}, {w} lanes")
                else:
                    np.testing.assert_array_equal(a, b, err_msg=f"{name}, {w} lanes, {job.iterations} iterations")
