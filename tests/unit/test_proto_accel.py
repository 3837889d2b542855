"""Accel jobs and results survive the wire exactly; broken job messages are named."""

import numpy as np
import pytest

from hetslam.accel import AccelJobError, NormalizeJob, RansacJob, run_job
from hetslam.accel.scenes import two_view_scene
from hetslam.transport import accel_messages as am
from hetslam.transport import codec
from hetslam.transport.errors import MalformedMessageError
from hetslam.transport.proto_gen import accel_pb2


def _wire(msg, msg_type):
    payload, encoding = codec.encode(msg)
    return codec.decode(payload, encoding, msg_type)


@pytest.fixture(scope="module")
def scene():
    x1, x2, _ = two_view_scene(300, outliers=0.2, seed=5)
    return x1, x2


def test_ransac_job_and_result_round_trip(scene):
    x1, x2 = scene
    job = RansacJob(x1, x2, iterations=50, sigma=1.0, seed=11)
    back = am.job_from_proto(_wire(am.job_to_proto(job, "j1", device_type="gpu"), accel_pb2.AccelJob))
    assert isinstance(back, RansacJob)
    assert np.array_equal(back.x1, x1) and np.array_equal(back.x2, x2)
    assert (back.iterations, back.sigma, back.seed, back.sample_sets) == (50, 1.0, 11, None)
    local = run_job(job)
    res = am.result_from_proto(_wire(am.result_to_proto(local, "j1", "w", "numpy", 3.0), accel_pb2.AccelResult))
    for name in ("H21", "inliers_h", "scores_h", "counts_h", "F21", "inliers_f", "scores_f", "counts_f", "sample_sets"):
        a, b = getattr(local, name), getattr(res, name)
        assert a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True), name
    assert (res.model, res.rh, res.best_iter_h, res.best_iter_f) == (local.model, local.rh, local.best_iter_h, local.best_iter_f)


def test_explicit_sample_sets_without_iterations(scene):
    x1, x2 = scene
    sets = np.arange(80, dtype=np.int32).reshape(10, 8)
    back = am.job_from_proto(_wire(am.job_to_proto(RansacJob(x1, x2, iterations=None, sample_sets=sets)), accel_pb2.AccelJob))
    assert back.iterations is None and np.array_equal(back.sample_sets, sets)
    assert run_job(back).scores_h.shape == (10,)


def test_normalize_single_frame_round_trip(scene):
    x1, _ = scene
    back = am.job_from_proto(_wire(am.job_to_proto(NormalizeJob(x1, None)), accel_pb2.AccelJob))
    assert back.points2 is None
    res = run_job(back)
    wire = am.result_from_proto(_wire(am.result_to_proto(res, "", "w", "numpy", 0.1), accel_pb2.AccelResult))
    assert wire.points2n is None and wire.T2 is None and np.array_equal(wire.T1, res.T1)


def test_bad_shapes_pass_the_wire_and_are_rejected_by_the_job_contract(scene):
    # the codec carries arrays as sent, so the error is the accel contract's own message
    x1, _ = scene
    back = am.job_from_proto(_wire(am.job_to_proto(NormalizeJob(np.zeros((5, 3)), None)), accel_pb2.AccelJob))
    with pytest.raises(AccelJobError, match=r"shape \(5, 3\), expected \(N, 2\)"):
        run_job(back)
    nan = x1.copy()
    nan[3, 0] = np.nan
    back = am.job_from_proto(_wire(am.job_to_proto(RansacJob(nan, x1, seed=0)), accel_pb2.AccelJob))
    with pytest.raises(AccelJobError, match="NaN"):
        run_job(back)


def test_empty_and_partial_jobs_are_malformed():
    with pytest.raises(MalformedMessageError, match="no job set"):
        am.job_from_proto(accel_pb2.AccelJob())
    with pytest.raises(MalformedMessageError, match="x2 missing"):
        msg = accel_pb2.AccelJob()
        msg.ransac_hf.x1.dtype = 1
        am.job_from_proto(msg)
    with pytest.raises(MalformedMessageError, match="not an accel job"):
        am.job_to_proto("normalize please")
    with pytest.raises(MalformedMessageError, match="seed"):
        am.job_to_proto(RansacJob(np.zeros((8, 2)), np.zeros((8, 2)), seed=-1))


def test_error_codes():
    err = am.error_to_proto("BAD_JOB", "x1: NaN", job_id="j", worker_id="w")
    back = _wire(err, accel_pb2.AccelError)
    assert am.error_code_name(back) == "BAD_JOB" and back.message == "x1: NaN"
