"""`hetslam view RUN --connect`: the viewer attached to a run through a real Zenoh router receives the
run's poses, frames, keyframes and map updates as the services publish them (protobuf on the run's
keys), plus the loops the store holds, and records them (read back with rerun's reader)."""

from __future__ import annotations

import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from needs import import_or_skip

import_or_skip("zenoh", "zenoh", "eclipse-zenoh (the 'services' extra) is not installed")
rr = pytest.importorskip("rerun", reason="rerun-sdk (the 'viewer' extra) is not installed")
from zenoh_procs import client_session, start_router  # noqa: E402

from hetslam.map.messages import InitialMap, KeyFrameState, MapUpdate, PointState, ResetMap  # noqa: E402
from hetslam.store import PoseRecord, SqliteStore  # noqa: E402
from hetslam.store.records import LoopRecord  # noqa: E402
from hetslam.transport import codec, keys  # noqa: E402
from hetslam.transport import slam_messages as sm  # noqa: E402
from hetslam.viewer.attach import ZenohAttachment  # noqa: E402
from hetslam.viewer.readback import last_array, read_columns  # noqa: E402
from hetslam.viewer.rerun_log import RerunSink  # noqa: E402

RUN = "live"


def _T_wc(x: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = [x, 0.0, 0.0]
    return T


def _kf(kid: int, x: float, pids, parent: int = -1) -> KeyFrameState:
    n = len(pids)
    return KeyFrameState(kid, kid, kid / 10, np.linalg.inv(_T_wc(x)), np.zeros((n, 2)), np.zeros((n, 2)),
                         np.zeros(n, np.int32), np.zeros(n), np.zeros((n, 32), np.uint8), np.asarray(pids, np.int64),
                         parent)


def _pt(pid: int) -> PointState:
    return PointState(pid, np.array([float(pid), 1.0, 5.0]), np.zeros(32, np.uint8), np.array([0, 0, 1.0]), 0.5, 9.0, 0, 0)


def _put(session, key: str, msg) -> None:
    import zenoh

    payload, encoding = codec.encode(msg)  # BLOCK, as the services publish (services/tracker.py)
    session.put(key, payload, encoding=encoding, congestion_control=zenoh.CongestionControl.BLOCK)


def _wait(cond, what: str, timeout_s: float = 15.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)


def test_attached_viewer_records_what_the_run_publishes(tmp_path):
    router, endpoint = start_router(tmp_path)
    pub, sub = client_session(endpoint), client_session(endpoint)
    db = tmp_path / "runs.db"
    store = SqliteStore(db)
    store.put_loop(RUN, LoopRecord(1, 0, 4, 0, 33, 1.02))
    rec = rr.RecordingStream("hetslam-test", recording_id=RUN)
    rrd = tmp_path / "live.rrd"
    rec.save(str(rrd))
    att = ZenohAttachment(sub, RUN, RerunSink(rec, rr), store_path=db)
    try:
        # each subscription reaches the router a moment after it is declared: probe every stream with a
        # message that changes nothing (no pose, an empty map, an empty update, frame 0) until it arrives
        img = np.full((48, 64), 128, np.uint8)
        probes = {"poses": (keys.poses(RUN), sm.pose_to_proto(RUN, PoseRecord(0, 0.0, None, "NOT_INITIALIZED", "probe"))),
                  "keyframes": (keys.keyframes(RUN), sm.map_message_to_proto(ResetMap(RUN))),
                  "map": (keys.map_updates(RUN), sm.map_message_to_proto(MapUpdate(RUN, 0))),
                  "frames": (keys.frames(RUN), sm.frame_to_proto(RUN, 0, 0.0, img))}
        for stream, (key, msg) in probes.items():
            _wait(lambda: (_put(pub, key, msg), time.sleep(0.05), att.received[stream] > 0)[2], f"a {stream} probe")
        base = dict(att.received)
        _put(pub, keys.keyframes(RUN), sm.map_message_to_proto(
            InitialMap(RUN, [_kf(0, 0.0, [1, 2, 3]), _kf(1, 1.0, [1, 2, 3], parent=0)], [_pt(1), _pt(2), _pt(3)])))
        # keys are not ordered against each other (a subscriber each): the update below must come after
        # the initial map it changes, so wait for that first (under load the two crossed, and the
        # InitialMap then reset the map the update had changed)
        _wait(lambda: att.received["keyframes"] - base["keyframes"] == 1, "the initial map")
        for i in range(1, 6):
            _put(pub, keys.frames(RUN), sm.frame_to_proto(RUN, i, i / 10, img))
            _put(pub, keys.poses(RUN), sm.pose_to_proto(RUN, PoseRecord(i, i / 10, _T_wc(0.2 * i), "OK")))
        _put(pub, keys.map_updates(RUN), sm.map_message_to_proto(
            MapUpdate(RUN, 1, points=[_pt(4)], removed_points=[2])))
        want = {"poses": 5, "frames": 5, "map": 1, "keyframes": 1}
        _wait(lambda: all(att.received[k] - base[k] == n for k, n in want.items()), f"every message (got {att.received})")
        time.sleep(1.5)  # the store is read for loops once a second
    finally:
        att.close()
        pub.close(), sub.close()
        router.stop()
    rec.flush()
    rec.disconnect()
    rows = read_columns(rrd)
    strip = np.asarray(rows["/world/trajectory"][-1]["LineStrips3D:strips"][0])
    np.testing.assert_allclose(strip[:, 0], [0.2 * i for i in range(1, 6)], atol=1e-6)
    pts = last_array(rows["/world/map_points"], "Points3D:positions")
    assert sorted(pts[:, 0].tolist()) == [1.0, 3.0, 4.0]
    frames = [r["frame"] for r in rows["/world/camera/image"] if r.get("EncodedImage:blob") is not None]
    assert sorted(set(frames)) == [0, 1, 2, 3, 4, 5]  # the probe(s) at frame 0
    assert any("loop closed: keyframe 1" in r["TextLog:text"][0] for r in rows["/log/loops"])
    assert len(last_array(rows["/world/graph/loops"], "LineStrips3D:strips")) == 1
    assert att.rejected == 0 and not att.queue.dropped


def _free_port() -> int:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_view_connect_web_ends_on_a_signal_with_its_counts(tmp_path, sig):
    """`hetslam view RUN --connect ... --web` as the compose viewer runs it: Ctrl-C and SIGTERM (docker
    stop) both end it at once, cleanly, with the counts of what it received (it once served the page
    again after the first Ctrl-C, and SIGTERM killed it without them)."""
    router, endpoint = start_router(tmp_path)
    cmd = [sys.executable, "-m", "hetslam.cli", "view", RUN, "--connect", endpoint, "--web",
           "--web-port", str(_free_port()), "--grpc-port", str(_free_port())]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        lines = []
        for line in proc.stdout:  # until it watches the run
            lines.append(line)
            if line.startswith(f"watching run {RUN}"):
                break
        assert proc.poll() is None, "".join(lines)
        proc.send_signal(sig)
        out, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        router.stop()
    assert proc.returncode == 0, out
    assert re.search(r"^received: \{'poses': 0, 'keyframes': 0, 'map': 0, 'frames': 0\}", out, re.M), out
