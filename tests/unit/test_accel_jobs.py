"""Bad jobs give a clear AccelJobError on every backend: never a crash, a hang or a wrong answer."""

import numpy as np
import pytest
from accel_helpers import DEVICE_BACKENDS, assert_same_ransac

from hetslam.accel import AccelJobError, NormalizeJob, RansacJob, run_job
from hetslam.accel.scenes import two_view_scene

BACKENDS = ["numpy", *DEVICE_BACKENDS]
X1, X2, _ = two_view_scene(50, outliers=0.1, seed=1)


def _bad_ransac_jobs():
    nan = X1.copy()
    nan[3, 1] = np.nan
    inf = X2.copy()
    inf[7, 0] = np.inf
    same_x = X1.copy()
    same_x[:, 0] = 100.0
    line = np.column_stack([X1[:, 0], 2 * X1[:, 0] + 3])
    dup = np.tile(X1[:5], (10, 1)), np.tile(X2[:5], (10, 1))
    sets = np.tile(np.arange(8), (4, 1))
    rep = sets.copy()
    rep[2, 5] = rep[2, 1]
    big = np.random.default_rng(0).uniform(0, 500, (8193, 2))
    return {
        "fewer than 8": (RansacJob(X1[:7], X2[:7], seed=0), "at least 8"),
        "NaN": (RansacJob(nan, X2, seed=0), "NaN or Inf"),
        "Inf": (RansacJob(X1, inf, seed=0), "NaN or Inf"),
        "shape": (RansacJob(X1[:, :1], X2, seed=0), "shape"),
        "3 columns": (RansacJob(np.column_stack([X1, X1[:, 0]]), X2, seed=0), "shape"),
        "length mismatch": (RansacJob(X1, X2[:40], seed=0), "x2 has 40"),
        "strings": (RansacJob(X1.astype(str), X2, seed=0), "dtype"),
        "complex": (RansacJob(X1.astype(complex), X2, seed=0), "dtype"),
        "zero deviation": (RansacJob(same_x, X2, seed=0), "zero deviation in x"),
        "collinear": (RansacJob(line, X2, seed=0), "collinear"),
        "duplicated": (RansacJob(*dup, seed=0), "distinct matches"),
        "index out of range": (RansacJob(X1, X2, iterations=4, sample_sets=sets + 43), "out of range"),
        "negative index": (RansacJob(X1, X2, iterations=4, sample_sets=sets - 1), "out of range"),
        "repeated index": (RansacJob(X1, X2, iterations=4, sample_sets=rep), "repeats"),
        "sets shape": (RansacJob(X1, X2, iterations=4, sample_sets=sets[:, :7]), "shape"),
        "sets float": (RansacJob(X1, X2, iterations=4, sample_sets=sets.astype(float)), "integers"),
        "sets vs iterations": (RansacJob(X1, X2, iterations=5, sample_sets=sets), "iterations=5"),
        "no seed": (RansacJob(X1, X2), "seed"),
        "sigma": (RansacJob(X1, X2, sigma=0.0, seed=0), "sigma"),
        "iterations": (RansacJob(X1, X2, iterations=0, seed=0), "iterations"),
        "too many matches": (RansacJob(big, big + 1, seed=0), "at most 8192"),
    }


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("case", list(_bad_ransac_jobs()))
def test_bad_ransac_job(backend, case):
    job, message = _bad_ransac_jobs()[case]
    with pytest.raises(AccelJobError, match=message):
        run_job(job, backend=backend)


@pytest.mark.parametrize("backend", BACKENDS)
def test_bad_normalize_jobs(backend):
    p = np.random.default_rng(0).uniform(0, 100, (20, 2))
    for job, message in [
        (NormalizeJob(p[:1], p), "at least 2"),
        (NormalizeJob(np.full((5, 2), 3.0), p), "zero deviation"),
        (NormalizeJob(p, np.vstack([p, [[np.nan, 1.0]]])), "NaN"),
        (NormalizeJob(np.zeros((4097, 2)) + np.arange(4097)[:, None], p), "at most 4096"),
        (NormalizeJob(p.ravel(), p), "shape"),
    ]:
        with pytest.raises(AccelJobError, match=message):
            run_job(job, backend=backend)


def test_unknown_backend_device_and_job():
    with pytest.raises(AccelJobError, match="unknown accel backend"):
        run_job(RansacJob(X1, X2, seed=0), backend="tpu")
    with pytest.raises(AccelJobError, match="numpy backend has one device"):
        run_job(RansacJob(X1, X2, seed=0), backend="numpy", device="no such device")
    with pytest.raises(AccelJobError, match="not an accel job"):
        run_job("ransac", backend="numpy")


@pytest.mark.needs_backend("opencl")
def test_unknown_device_names_the_devices_found():
    with pytest.raises(AccelJobError, match="no device named 'no such device'; found"):
        run_job(RansacJob(X1, X2, seed=0), backend="opencl", device="no such device")


def _scene_faults():
    """Jobs whose arrays are well formed but whose scene RANSAC cannot use (check_ransac_scene)."""
    same_x = X1.copy()
    same_x[:, 0] = 100.0
    line = np.column_stack([X1[:, 0], 2 * X1[:, 0] + 3])
    dup = np.tile(X1[:5], (10, 1)), np.tile(X2[:5], (10, 1))
    return {
        "zero deviation": ((same_x, X2), "ransac job x1: zero deviation in x"),
        "collinear": ((X1, line), "ransac job x2: all points are collinear"),
        "duplicated": (dup, "only 5 distinct matches"),
    }


@pytest.mark.parametrize("case", list(_scene_faults()))
def test_validate_ransac_is_inputs_then_scene_then_sets(case):
    """validate_ransac_inputs passes a well-formed job with a bad scene (a device may start on
    it), check_ransac_scene names the fault, validate_ransac does both; on a good job the three
    pieces give what validate_ransac gives."""
    from hetslam.accel.jobs import check_ransac_scene, ransac_sets, validate_ransac, validate_ransac_inputs

    (x1, x2), message = _scene_faults()[case]
    job = RansacJob(x1, x2, iterations=30, seed=4)
    inputs = validate_ransac_inputs(job)
    assert inputs.iterations == 30 and inputs.sets is None and inputs.seed == 4
    with pytest.raises(AccelJobError, match=message):
        check_ransac_scene(inputs.x1, inputs.x2)
    with pytest.raises(AccelJobError, match=message):
        validate_ransac(job)
    good = RansacJob(X1, X2, iterations=30, seed=4)
    x1v, x2v, sets, sigma = validate_ransac(good)
    inputs = validate_ransac_inputs(good)
    check_ransac_scene(inputs.x1, inputs.x2)
    np.testing.assert_array_equal(ransac_sets(inputs), sets)
    np.testing.assert_array_equal(inputs.x1, x1v)
    assert sigma == inputs.sigma == 1.0 and sets.shape == (30, 8)
    explicit = validate_ransac_inputs(RansacJob(X1, X2, iterations=None, sample_sets=sets))
    assert explicit.iterations == 30 and ransac_sets(explicit) is explicit.sets


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("case", list(_scene_faults()))
def test_a_scene_fault_is_reported_before_a_parameter_fault(backend, case):
    """The order of the checks survives the split: a job with a bad scene and a bad sigma, seed or
    sample sets reports the scene, as one pass over the checks in order always did."""
    (x1, x2), message = _scene_faults()[case]
    bad_sets = np.tile(np.arange(8), (4, 1)) + 100
    for job in (RansacJob(x1, x2, sigma=0.0, seed=0), RansacJob(x1, x2), RansacJob(x1, x2, iterations=4, sample_sets=bad_sets)):
        with pytest.raises(AccelJobError, match=message):
            run_job(job, backend=backend)


@pytest.mark.parametrize("backend", DEVICE_BACKENDS)
def test_device_runs_good_jobs_right_after_scene_faults(backend):
    """A scene fault is found on the host while the kernels already run on it: the job raises once
    the queue is drained, and the next job (same sizes, so the same buffers and arguments) gets
    its own answer, not the faulty one's."""
    x1, x2, _ = two_view_scene(300, planar=0.0, outliers=0.2, noise_px=1.0, seed=8)
    ref = run_job(RansacJob(x1, x2, iterations=40, seed=2))
    same_y = x2.copy()
    same_y[:, 1] = 7.0
    for bad, message in (((x1, same_y), "zero deviation in y"), ((np.tile(x1[:3], (100, 1)), np.tile(x2[:3], (100, 1))), "only 3 distinct")):
        with pytest.raises(AccelJobError, match=message):
            run_job(RansacJob(*bad, iterations=40, seed=2), backend=backend)
        got = run_job(RansacJob(x1, x2, iterations=40, seed=2), backend=backend)
        assert_same_ransac(ref, got, 300)
