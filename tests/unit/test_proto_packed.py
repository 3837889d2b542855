"""Packed payloads (AccelJob / AccelResult v2): arrays beside a protobuf header, read as views."""

import numpy as np
import pytest

from hetslam.accel import AccelJobError, NormalizeJob, OrbJob, RansacJob, run_job
from hetslam.accel.scenes import two_view_scene
from hetslam.transport import accel_messages as am
from hetslam.transport import codec, packed
from hetslam.transport.errors import MalformedMessageError, WrongSchemaError, WrongVersionError
from hetslam.transport.proto_gen import accel_pb2, common_pb2


@pytest.fixture(scope="module")
def scene():
    x1, x2, _ = two_view_scene(300, outliers=0.2, seed=5)
    return x1, x2


def _orb_image():
    rng = np.random.default_rng(0)
    img = np.kron(rng.integers(0, 256, (60, 80)), np.ones((4, 4))).astype(np.uint8)  # 240x320 blocks: corners
    return img


def test_payload_is_a_protobuf_packed_message_with_aligned_arrays(scene):
    x1, x2 = scene
    payload, encoding = am.pack_job(RansacJob(x1, x2, iterations=50, seed=3), "j7", device_type="gpu")
    assert encoding == "application/protobuf;hetslam.AccelJob/v2"
    outer = common_pb2.Packed.FromString(bytes(payload))  # any protobuf reader can split it
    header = accel_pb2.AccelJob.FromString(outer.header)
    assert header.job_id == "j7" and header.device_type == "gpu" and header.ransac_hf.x1.data == b""
    start = bytes(payload).index(outer.arrays)
    assert start % packed.ALIGN == 0 and header.ransac_hf.x2.offset % packed.ALIGN == 0
    got = np.frombuffer(outer.arrays, "<f8", count=x2.size, offset=header.ransac_hf.x2.offset).reshape(x2.shape)
    assert np.array_equal(got, x2)


@pytest.mark.parametrize("points2", [True, False])
def test_normalize_job_and_result_round_trip(scene, points2):
    x1, x2 = scene
    job = NormalizeJob(x1, x2 if points2 else None)
    payload, encoding = am.pack_job(job, "n")
    msg, back, version = am.unpack_job(bytes(payload), encoding)
    assert version == 2 and msg.job_id == "n" and np.array_equal(back.points1, x1)
    assert not back.points1.flags.writeable  # a view of the received bytes: jobs are read-only
    assert (back.points2 is None) == (not points2)
    res = run_job(back)
    rmsg, wire = am.unpack_result(*am.pack_result(res, "n", "w", "numpy", 0.5))
    assert rmsg.compute_ms == 0.5 and np.array_equal(wire.points1n, res.points1n) and np.array_equal(wire.T1, res.T1)
    assert wire.points1n.flags.writeable and (wire.T2 is None) == (not points2)


def test_ransac_result_round_trip_keeps_dtypes_and_nans(scene):
    x1, x2 = scene
    res = run_job(RansacJob(x1, x2, iterations=40, seed=2))
    _, wire = am.unpack_result(*am.pack_result(res, "r", "w", "numpy", 1.0))
    for name in ("H21", "inliers_h", "scores_h", "counts_h", "F21", "inliers_f", "scores_f", "counts_f", "sample_sets"):
        a, b = getattr(res, name), getattr(wire, name)
        assert a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True), name
    assert (wire.model, wire.rh, wire.best_iter_h) == (res.model, res.rh, res.best_iter_h)


def test_orb_job_and_result_round_trip():
    img = _orb_image()
    job = OrbJob(img, n_features=500, scale_factor=1.25, n_levels=4, ini_th_fast=22, min_th_fast=8)
    _, back, _ = am.unpack_job(*am.pack_job(job))
    assert back.settings() == job.settings() and np.array_equal(back.image, img) and back.image.dtype == np.uint8
    res = run_job(back)
    assert len(res) > 100
    _, wire = am.unpack_result(*am.pack_result(res, "o", "w", "numpy", 1.0))
    for name in am.ORB_RESULT_ARRAYS:
        assert getattr(wire, name).dtype == getattr(res, name).dtype and np.array_equal(getattr(wire, name), getattr(res, name))


def test_orb_settings_without_a_wire_form_get_the_contracts_error():
    with pytest.raises(AccelJobError, match="orb job n_levels: 3.0 is not an integer"):
        am.pack_job(OrbJob(_orb_image(), n_levels=3.0))
    with pytest.raises(AccelJobError, match=r"orb job n_features: -5, expected 1\.\."):
        am.pack_job(OrbJob(_orb_image(), n_features=-5))


def test_non_contiguous_and_other_dtype_arrays_are_packed_as_they_are(scene):
    x1, _ = scene
    strided = np.asfortranarray(x1.astype(np.float32))
    _, back, _ = am.unpack_job(*am.pack_job(NormalizeJob(strided, None)))
    assert back.points1.dtype == np.float32 and np.array_equal(back.points1, strided)


def test_plain_v1_jobs_still_decode(scene):
    x1, x2 = scene
    payload, encoding = codec.encode(am.job_to_proto(RansacJob(x1, x2, iterations=30, seed=1), "old"))
    msg, back, version = am.unpack_job(payload, encoding)
    assert version == 1 and msg.job_id == "old" and np.array_equal(back.x2, x2) and back.seed == 1


def test_versions_and_types_are_checked(scene):
    x1, _ = scene
    payload, _ = am.pack_job(NormalizeJob(x1, None))
    with pytest.raises(WrongVersionError, match=r"schema v3, this build speaks v2 or v1"):
        am.unpack_job(bytes(payload), "application/protobuf;hetslam.AccelJob/v3")
    with pytest.raises(WrongSchemaError, match="expected message hetslam.AccelJob"):
        am.unpack_job(bytes(payload), "application/protobuf;hetslam.AccelResult/v2")
    with pytest.raises(WrongVersionError):  # a packed result is never read as plain v1
        am.unpack_result(bytes(payload), codec.encoding_of(accel_pb2.AccelResult))


def _broken(payload: bytes, how: str) -> bytes:
    outer = common_pb2.Packed.FromString(payload)
    header = accel_pb2.AccelJob.FromString(outer.header)
    if how == "truncated":
        return payload[:-10]
    if how == "offset":
        header.normalize.points1.offset = len(outer.arrays) + 8
    if how == "unaligned":
        header.normalize.points1.offset = 4
    if how == "shape":
        header.normalize.points1.shape[:] = [10_000, 2]
    if how == "both":
        header.normalize.points1.data = b"\0" * 16
    return common_pb2.Packed(header=header.SerializeToString(), arrays=outer.arrays).SerializeToString()


@pytest.mark.parametrize(
    "how, match",
    [
        ("truncated", "runs past the"),
        ("offset", "normalize job points1: 4800 bytes at offset"),
        ("unaligned", "normalize job points1: 4800 bytes at offset 4"),
        ("shape", "normalize job points1: 160000 bytes"),
        ("both", "normalize job points1: has both inline data and a packed offset"),
    ],
)
def test_broken_packed_payloads_are_named(scene, how, match):
    x1, _ = scene
    payload, encoding = am.pack_job(NormalizeJob(x1, None))
    with pytest.raises(MalformedMessageError, match=match):
        am.unpack_job(_broken(bytes(payload), how), encoding)


def test_garbage_and_empty_packed_payloads_are_malformed():
    enc = am.JOB_ENCODING
    with pytest.raises(MalformedMessageError, match="wire type"):
        am.unpack_job(b"\x08\x01", enc)
    with pytest.raises(MalformedMessageError, match="without a header"):
        am.unpack_job(b"", enc)
    with pytest.raises(MalformedMessageError, match="does not parse"):
        am.unpack_job(common_pb2.Packed(header=b"\xff\xff", arrays=bytes(8)).SerializeToString(), enc)
    with pytest.raises(MalformedMessageError, match="normalize job points1: 16 bytes at offset 0 do not lie in the 0 bytes"):
        header = accel_pb2.AccelJob(normalize=accel_pb2.NormalizeJob(points1=common_pb2.Array(dtype=1, shape=[1, 2], offset=0)))
        am.unpack_job(common_pb2.Packed(header=header.SerializeToString()).SerializeToString(), enc)
