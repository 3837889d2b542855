"""SLAM wire messages: frames, poses, status and map messages round trip; bad content is named."""

from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hetslam.map.messages import InitialMap, KeyFrameState, MapUpdate, NewKeyFrame, PointState, ResetMap
from hetslam.store import PoseRecord, RunStatus
from hetslam.transport import codec
from hetslam.transport import slam_messages as sm
from hetslam.transport.errors import MalformedMessageError, WrongSchemaError
from hetslam.transport.proto_gen import frames_pb2, slam_pb2


def _wire(msg):
    payload, encoding = codec.encode(msg)
    return codec.decode(payload, encoding, type(msg))


@pytest.mark.parametrize("encoding", ["png", "raw"])
@pytest.mark.parametrize("shape", [(48, 64), (48, 64, 3)])
def test_frame_round_trip(encoding, shape):
    img = np.random.default_rng(0).integers(0, 256, shape, dtype=np.uint8)
    f = sm.frame_from_proto(_wire(sm.frame_to_proto("r", 3, 0.5, img, encoding, last=True)))
    assert (f.run, f.index, f.timestamp, f.last) == ("r", 3, 0.5, True) and np.array_equal(f.image, img)


def test_frame_rejections():
    with pytest.raises(MalformedMessageError, match="uint8"):
        sm.frame_to_proto("r", 0, 0.0, np.zeros((4, 4), np.float32))
    msg = sm.frame_to_proto("r", 1, 0.0, np.zeros((4, 5), np.uint8), "raw")
    msg.image.data = msg.image.data[:-1]
    with pytest.raises(MalformedMessageError, match="19 bytes for a 5x4x1 raw image"):
        sm.frame_from_proto(msg)
    msg = sm.frame_to_proto("r", 2, 0.0, np.zeros((4, 5), np.uint8), "png")
    msg.image.data = b"not a png"
    with pytest.raises(MalformedMessageError, match="PNG data does not decode"):
        sm.frame_from_proto(msg)
    with pytest.raises(MalformedMessageError, match="unspecified"):
        sm.frame_from_proto(frames_pb2.Frame(run="r"))


def test_pose_from_a_track_result_is_T_wc():
    T_cw = np.eye(4)
    T_cw[:3, :3] = Rotation.from_rotvec([0.1, 0.2, 0.3]).as_matrix()
    T_cw[:3, 3] = [1, 2, 3]
    result = SimpleNamespace(index=4, timestamp=0.4, state=SimpleNamespace(value="OK"), reason="", T_cw=T_cw, new_keyframe=2)
    rec = sm.pose_record_from_track_result(result)
    assert np.allclose(rec.T_wc @ T_cw, np.eye(4)) and rec.keyframe_id == 2
    run, back = sm.pose_from_proto(_wire(sm.pose_to_proto("r", rec)))
    assert run == "r" and back.state == "OK" and back.keyframe_id == 2 and np.allclose(back.T_wc, rec.T_wc)
    lost = SimpleNamespace(index=5, timestamp=0.5, state="LOST", reason="too few matches", T_cw=None)
    _, back = sm.pose_from_proto(_wire(sm.pose_to_proto("r", sm.pose_record_from_track_result(lost))))
    assert back.T_wc is None and back.reason == "too few matches" and back.keyframe_id == -1


def test_pose_and_status_with_unknown_state_are_malformed():
    msg = sm.pose_to_proto("r", PoseRecord(0, 0.0, None, "LOST"))
    msg.state = 0
    with pytest.raises(MalformedMessageError, match="tracking state 0"):
        sm.pose_from_proto(msg)
    st = _wire(sm.status_to_proto(RunStatus("r", "INITIALIZING", "waiting for parallax", 3, 0, 0, 0, 2, 0.2)))
    assert sm.status_from_proto(st).reason == "waiting for parallax"


def _kf(i: int, n: int = 5) -> KeyFrameState:
    rng = np.random.default_rng(i)
    T = np.eye(4)
    T[:3, 3] = [i, 0, 0]
    return KeyFrameState(i, 10 * i, i / 2, T, rng.normal(size=(n, 2)), rng.normal(size=(n, 2)), np.arange(n, dtype=np.int32),
                         rng.uniform(0, 360, n), rng.integers(0, 256, (n, 32), dtype=np.uint8), np.arange(n) - 2, parent=i - 1)  # fmt: skip


def _pt(i: int) -> PointState:
    return PointState(i, np.array([i, 2.0, 3.0]), np.full(32, i, np.uint8), np.array([0, 0, 1.0]), 0.5, 8.0, 0, 1)


def _eq(a, b) -> bool:
    return all(np.array_equal(np.asarray(getattr(a, f)), np.asarray(getattr(b, f))) for f in vars(a))


def test_map_messages_round_trip():
    msgs = [
        NewKeyFrame("r", _kf(3), {1: 2}, {1: 1}),
        InitialMap("r", [_kf(0), _kf(1)], [_pt(0), _pt(1)]),
        ResetMap("r"),
        MapUpdate("r", 7, [_kf(2)], [_pt(5)], [1, 2], [0], {3: 4}, processed_keyframe=2),
    ]
    for m in msgs:
        back = sm.map_message_from_proto(_wire(sm.map_message_to_proto(m)))
        assert type(back) is type(m)
        for f in vars(m):
            a, b = getattr(m, f), getattr(back, f)
            if isinstance(a, list) and a and hasattr(a[0], "__dict__"):
                assert all(_eq(x, y) for x, y in zip(a, b)), f
            elif hasattr(a, "__dict__"):
                assert _eq(a, b), f
            else:
                assert a == b, f


def test_keyframe_with_inconsistent_arrays_is_named():
    msg = sm.map_message_to_proto(NewKeyFrame("r", _kf(1)))
    sm.array_to_proto(np.zeros((4, 32), np.uint8), msg.keyframe.desc)
    with pytest.raises(MalformedMessageError, match=r"keyframe 1 desc: shape \(4, 32\), expected \(5, 32\)"):
        sm.map_message_from_proto(msg)


def test_keyframe_key_accepts_only_its_types():
    payload, encoding = codec.encode(slam_pb2.ResetMap(run="r"))
    assert isinstance(codec.decode_one_of(payload, encoding, sm.KEYFRAME_STREAM_TYPES), slam_pb2.ResetMap)
    payload, encoding = codec.encode(slam_pb2.Pose(run="r"))
    with pytest.raises(WrongSchemaError, match="expected one of hetslam.NewKeyframe/v1"):
        codec.decode_one_of(payload, encoding, sm.KEYFRAME_STREAM_TYPES)
