"""Codec round trips and rejections: encoding with schema version, arrays, transforms, keys."""

import numpy as np
import pytest
from needs import import_or_skip
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from hetslam.transport import codec, keys
from hetslam.transport.arrays import array_from_proto, array_to_proto, transform_from_proto, transform_to_proto
from hetslam.transport.errors import BadKeyError, MalformedMessageError, WrongSchemaError, WrongVersionError
from hetslam.transport.proto_gen import accel_pb2, common_pb2, frames_pb2, slam_pb2


def _pose_msg():
    msg = slam_pb2.Pose(run="r1", frame_index=7, timestamp=1.25, state=slam_pb2.OK, reason="")
    transform_to_proto(np.eye(4), out=msg.T_wc)
    return msg


def test_encode_carries_schema_version_and_round_trips():
    msg = _pose_msg()
    payload, encoding = codec.encode(msg)
    assert encoding == "application/protobuf;hetslam.Pose/v1"
    assert codec.decode(payload, encoding, slam_pb2.Pose) == msg


def test_encoding_string_matches_zenohs_own():
    zenoh = import_or_skip("zenoh", "zenoh", "eclipse-zenoh (the 'services' extra) is not installed")
    enc = codec.zenoh_encoding(slam_pb2.Pose)
    assert str(enc) == codec.encoding_of(slam_pb2.Pose)
    assert str(zenoh.Encoding(codec.encoding_of(slam_pb2.Pose))) == str(enc)
    payload, encoding = codec.encode(_pose_msg())
    assert codec.decode(zenoh.ZBytes(payload), zenoh.Encoding(encoding), slam_pb2.Pose).frame_index == 7


def test_wrong_version_is_named():
    payload, _ = codec.encode(_pose_msg())
    with pytest.raises(WrongVersionError, match="v2.*speaks v1"):
        codec.decode(payload, "application/protobuf;hetslam.Pose/v2", slam_pb2.Pose)
    with pytest.raises(WrongVersionError, match="no version"):
        codec.decode(payload, "application/protobuf;hetslam.Pose", slam_pb2.Pose)


def test_wrong_type_and_wrong_mime_are_named():
    payload, encoding = codec.encode(_pose_msg())
    with pytest.raises(WrongSchemaError, match="expected message hetslam.Frame, got hetslam.Pose"):
        codec.decode(payload, encoding, frames_pb2.Frame)
    with pytest.raises(WrongSchemaError, match="text/plain"):
        codec.decode(payload, "text/plain", slam_pb2.Pose)
    with pytest.raises(WrongSchemaError):
        codec.decode(payload, None, slam_pb2.Pose)


def test_malformed_bytes_are_named():
    _, encoding = codec.encode(_pose_msg())
    with pytest.raises(MalformedMessageError, match="hetslam.Pose/v1: 3 bytes do not parse"):
        codec.decode(b"\xff\xff\xff", encoding, slam_pb2.Pose)


def test_parse_encoding_forms():
    assert codec.parse_encoding("application/protobuf;hetslam.AccelJob/v12") == ("application/protobuf", "hetslam.AccelJob", 12)
    assert codec.parse_encoding("application/protobuf;x/vX") == ("application/protobuf", "x/vX", None)
    assert codec.parse_encoding("text/plain") == ("text/plain", None, None)


@settings(max_examples=60, deadline=None)
@given(
    dtype=st.sampled_from(["<f8", "<f4", "<i4", "<i8", "u1", "?"]),
    shape=st.lists(st.integers(0, 5), min_size=0, max_size=3),
    seed=st.integers(0, 2**32 - 1),
)
def test_array_round_trip(dtype, shape, seed):
    rng = np.random.default_rng(seed)
    a = (rng.normal(size=shape) * 100).astype(dtype)
    back = array_from_proto(array_to_proto(a), "a")
    assert back.dtype == np.dtype(dtype) and back.shape == a.shape
    assert np.array_equal(back, a)
    assert back.flags.writeable


def test_array_rejections_name_the_field():
    msg = array_to_proto(np.zeros((5, 2)))
    with pytest.raises(MalformedMessageError, match=r"x1: shape \(5, 2\), expected \(N, 3\)"):
        array_from_proto(msg, "x1", shape=(None, 3))
    with pytest.raises(MalformedMessageError, match="x1: dtype float64, expected int32"):
        array_from_proto(msg, "x1", dtype=np.int32)
    msg.data = msg.data[:-8]
    with pytest.raises(MalformedMessageError, match="x1: 72 bytes of data for shape"):
        array_from_proto(msg, "x1")
    with pytest.raises(MalformedMessageError, match="unspecified"):
        array_from_proto(common_pb2.Array(shape=[1], data=b"\0"), "x1")
    with pytest.raises(MalformedMessageError, match="complex128 has no wire form"):
        array_to_proto(np.zeros(2, dtype=complex))


@pytest.mark.parametrize("form", ["matrix", "quat"])
def test_transform_round_trip(form):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec([0.3, -0.2, 1.1]).as_matrix()
    T[:3, 3] = [1.0, -2.0, 3.5]
    back = transform_from_proto(transform_to_proto(T, form), "T")
    assert np.allclose(back, T, atol=1e-12)


def test_transform_rejections():
    bad = common_pb2.Transform()
    bad.matrix.m[:] = [1.0] * 12
    with pytest.raises(MalformedMessageError, match="T_wc: matrix has 12 values"):
        transform_from_proto(bad, "T_wc")
    scaled = np.eye(4)
    scaled[:3, :3] *= 2
    bad.matrix.m[:] = scaled.reshape(-1).tolist()
    with pytest.raises(MalformedMessageError, match="not a rotation"):
        transform_from_proto(bad, "T_wc")
    nan = np.eye(4)
    nan[0, 3] = np.nan
    bad.matrix.m[:] = nan.reshape(-1).tolist()
    with pytest.raises(MalformedMessageError, match="NaN"):
        transform_from_proto(bad, "T_wc")
    q = common_pb2.Transform()
    q.quat.qw = 2.0
    with pytest.raises(MalformedMessageError, match="quaternion norm"):
        transform_from_proto(q, "T_wc")
    with pytest.raises(MalformedMessageError, match="neither"):
        transform_from_proto(common_pb2.Transform(), "T_wc")


def test_keys_follow_the_key_space():
    assert keys.frames("kitti07") == "hetslam/run/kitti07/frames"
    assert keys.parse_run_key("hetslam/run/kitti07/poses") == ("kitti07", "poses")
    assert keys.job("w-1", "ransac_hf") == "hetslam/accel/jobs/w-1/ransac_hf"
    assert keys.parse_job_key("hetslam/accel/jobs/w-1/normalize") == ("w-1", "normalize")
    tok = keys.worker_token("opencl", "w-1", "gpu0")
    assert tok == "hetslam/accel/workers/opencl/w-1/gpu0"
    assert keys.parse_worker_token(tok) == ("opencl", "w-1", "gpu0")
    assert keys.caps("w-1") == "hetslam/accel/caps/w-1"


@pytest.mark.parametrize("bad", ["", "a/b", "a*", "$x", "a b", "q?"])
def test_keys_reject_bad_segments(bad):
    with pytest.raises(BadKeyError, match="not a valid key segment"):
        keys.frames(bad)


def test_keys_reject_foreign_keys():
    with pytest.raises(BadKeyError):
        keys.parse_job_key("hetslam/accel/jobs/w/svd")
    with pytest.raises(BadKeyError):
        keys.parse_run_key("hetslam/run/r/other")
    with pytest.raises(BadKeyError):
        keys.job("w", "svd")


def test_every_message_type_has_a_distinct_encoding():
    types = [frames_pb2.Frame, slam_pb2.NewKeyframe, slam_pb2.InitialMap, slam_pb2.MapUpdate, slam_pb2.Pose,
             slam_pb2.TrackerStatus, accel_pb2.AccelJob, accel_pb2.AccelResult, accel_pb2.AccelError,
             accel_pb2.WorkerCapabilities]  # fmt: skip
    encodings = {codec.encoding_of(t) for t in types}
    assert len(encodings) == len(types)
    assert all(e.endswith("/v1") for e in encodings)
