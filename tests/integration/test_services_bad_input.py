"""Tracker and mapper services as real processes: malformed and wrong-version messages on every key
they read (frames, map -> tracker; keyframes, poses, status -> mapper) are logged, counted by kind,
dropped, and the services go on serving (a valid message afterwards is handled)."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
from needs import import_or_skip
from waiting import wait_until

zenoh = import_or_skip("zenoh", "zenoh", "eclipse-zenoh (the 'services' extra) is not installed")

from hetslam.store import PoseRecord, SqliteStore  # noqa: E402
from hetslam.transport import codec, keys  # noqa: E402
from hetslam.transport import slam_messages as sm  # noqa: E402
from hetslam.services.health import query_health  # noqa: E402
from hetslam.transport.proto_gen import frames_pb2, slam_pb2  # noqa: E402
from hetslam.services.topology import Topology  # noqa: E402

RUN = "bad-input"


@pytest.fixture(scope="module")
def services(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bad-input")
    topo = Topology(tmp, workers=0, router_port=0, api_port=0)
    topo.start_router()
    topo.start_mapper()
    topo.start_tracker()
    session = topo.session()
    try:
        topo.wait_ready(60, session)
        time.sleep(0.3)
        yield topo, session
    finally:
        session.close()
        codes = topo.stop()
        assert codes["tracker"] == 0 and codes["mapper"] == 0, codes  # still stop cleanly after all of it


def _health(session, service: str) -> dict:
    (h,) = query_health(session, service)
    return h


def _wait(cond, what: str, timeout_s: float = 20.0):
    return wait_until(cond, what, timeout_s, poll_s=0.05)


def _bad_samples(good_msg):
    """(payload, encoding, expected code) for one key: garbage bytes, a wrong version, another type,
    no protobuf at all."""
    payload, encoding = codec.encode(good_msg)
    name = type(good_msg).DESCRIPTOR.full_name
    return [
        (b"\xff\x00garbage" * 3, encoding, "MALFORMED"),
        (payload, f"application/protobuf;{name}/v9", "WRONG_VERSION"),
        (payload, "application/protobuf;hetslam.AccelJob/v1", "MALFORMED"),
        (payload, "text/plain", "MALFORMED"),
    ]


def _put(session, key: str, msg) -> None:
    payload, encoding = codec.encode(msg)
    session.put(key, payload, encoding=encoding)


def _send_bad(session, key: str, good_msg) -> int:
    samples = _bad_samples(good_msg)
    for payload, encoding, _ in samples:
        session.put(key, payload, encoding=encoding)
    return len(samples)


def _frame(index: int) -> frames_pb2.Frame:
    img = np.random.default_rng(index).integers(0, 255, (120, 160), dtype=np.uint8)
    return sm.frame_to_proto(RUN, index, index * 0.1, img)


def test_tracker_rejects_bad_frames_and_map_updates_and_keeps_tracking(services):
    _, session = services
    n = _send_bad(session, keys.frames(RUN), _frame(0))
    n_map = _send_bad(session, keys.map_updates(RUN), slam_pb2.MapUpdate(run=RUN, seq=1))
    # content errors: a frame whose PNG does not decode, a frame naming another run
    broken = _frame(1)
    broken.image.data = b"not a png"
    _put(session, keys.frames(RUN), broken)
    _put(session, keys.frames(RUN), sm.frame_to_proto("another-run", 3, 0.3, np.zeros((120, 160), np.uint8)))

    rejected = _wait(lambda: (r := _health(session, "tracker")["rejected"]) and sum(
        v for k, v in r.items() if k.startswith("frames/")) >= n + 2 and r, "the tracker to count the bad frames")
    assert rejected.get("frames/WRONG_VERSION") == 1
    assert rejected.get("frames/MALFORMED") == n - 1 + 2
    _wait(lambda: sum(v for k, v in _health(session, "tracker")["rejected"].items() if k.startswith("map/")) >= n_map,
          "the tracker to count the bad map updates")
    assert _health(session, "tracker")["rejected"]["map/WRONG_VERSION"] == 1

    # still serving: a good frame gets its outcome (a random image: not initialized, with a reason)
    got = []
    sub = session.declare_subscriber(keys.poses(RUN), lambda s: got.append(sm.pose_from_proto(
        codec.decode(s.payload, s.encoding, slam_pb2.Pose))[1]))
    time.sleep(0.3)
    _put(session, keys.frames(RUN), _frame(4))
    _wait(lambda: got, "a pose for a good frame after the bad ones")
    sub.undeclare()
    assert got[0].frame_index == 4 and got[0].state in ("NOT_INITIALIZED", "INITIALIZING") and got[0].reason
    assert RUN in _health(session, "tracker")["runs"]


def test_mapper_rejects_bad_keyframes_poses_and_status_and_keeps_recording(services):
    topo, session = services
    n_kf = _send_bad(session, keys.keyframes(RUN), slam_pb2.ResetMap(run=RUN))
    n_pose = _send_bad(session, keys.poses(RUN), sm.pose_to_proto(RUN, PoseRecord(0, 0.0, None, "LOST", "why")))
    n_status = _send_bad(session, keys.status(RUN), slam_pb2.TrackerStatus(run=RUN, state=slam_pb2.OK))
    # a keyframe message of a type the key does not carry, and a pose with an unspecified state
    _put(session, keys.keyframes(RUN), slam_pb2.Pose(run=RUN))
    _put(session, keys.poses(RUN), slam_pb2.Pose(run=RUN, frame_index=5))

    def counts():
        r = _health(session, "mapper")["rejected"]
        by = {s: sum(v for k, v in r.items() if k.startswith(s + "/")) for s in ("keyframes", "poses", "status")}
        return (by["keyframes"] >= n_kf + 1 and by["poses"] >= n_pose + 1 and by["status"] >= n_status) and r

    rejected = _wait(counts, "the mapper to count every bad message")
    for stream in ("keyframes", "poses", "status"):
        assert rejected[f"{stream}/WRONG_VERSION"] == 1, rejected

    # still recording: a good pose reaches the store
    T = np.eye(4)
    T[:3, 3] = [1.0, 2.0, 3.0]
    _put(session, keys.poses(RUN), sm.pose_to_proto(RUN, PoseRecord(7, 0.7, T, "OK")))
    store = SqliteStore(topo.db, readonly=True)
    try:
        rec = _wait(lambda: [p for p in store.poses(RUN) if p.frame_index == 7], "the good pose in the store")
    finally:
        store.close()
    np.testing.assert_allclose(rec[0].T_wc, T)
    assert "mapper" in {h["service"] for h in query_health(session)}
    assert json.dumps(_health(session, "mapper"))  # the health answer stays valid JSON
