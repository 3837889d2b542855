"""Recorder (Zenoh -> store), /workers over Zenoh, and the API as a real uvicorn process."""

from __future__ import annotations

import time

import numpy as np
import pytest
from needs import import_or_skip

zenoh = import_or_skip("zenoh", "zenoh", "eclipse-zenoh (the 'services' extra) is not installed")
pytest.importorskip("fastapi", reason="fastapi (the 'services' extra) is not installed")
import httpx  # noqa: E402
from fastapi.testclient import TestClient  # noqa: E402
from zenoh_procs import Proc, client_session, free_port, start_router, start_worker  # noqa: E402

from hetslam.accel import NormalizeJob  # noqa: E402
from hetslam.api import create_app  # noqa: E402
from hetslam.api.workers import ZenohWorkers  # noqa: E402
from hetslam.map.messages import InitialMap, KeyFrameState, MapUpdate, NewKeyFrame, PointState  # noqa: E402
from hetslam.store import PoseRecord, RunStatus, SqliteStore  # noqa: E402
from hetslam.transport import codec, keys  # noqa: E402
from hetslam.transport import slam_messages as sm  # noqa: E402
from hetslam.services.pool import WorkerPool  # noqa: E402
from hetslam.transport.proto_gen import slam_pb2  # noqa: E402
from hetslam.services.recorder import RunRecorder  # noqa: E402


@pytest.fixture(scope="module")
def topology(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("svc")
    router, endpoint = start_router(tmp)
    worker = start_worker(tmp, endpoint, "wr")
    session = client_session(endpoint)
    try:
        yield tmp, endpoint, session
    finally:
        session.close()
        worker.stop()
        router.stop()


def _T(x: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = [x, 0.0, 0.0]
    return T


def _kf(kf_id: int, frame: int, x: float, n: int = 6) -> KeyFrameState:
    rng = np.random.default_rng(kf_id)
    return KeyFrameState(id=kf_id, frame_index=frame, timestamp=frame / 10, T_cw=_T(-x), uv=rng.uniform(0, 600, (n, 2)),
                         uvu=rng.uniform(0, 600, (n, 2)), octave=np.zeros(n, np.int32), angle=rng.uniform(0, 360, n),
                         desc=rng.integers(0, 256, (n, 32), dtype=np.uint8), point_ids=np.arange(n) - 1)  # fmt: skip


def _pt(pid: int, x: float) -> PointState:
    return PointState(id=pid, pos=np.array([x, 1.0, 5.0]), desc=np.full(32, pid, np.uint8), normal=np.array([0, 0, 1.0]),
                      min_dist=0.5, max_dist=9.0, first_kf=0, ref_kf=0)  # fmt: skip


def _put(session, key: str, msg) -> None:
    payload, encoding = codec.encode(msg)
    session.put(key, payload, encoding=encoding)


def _wait(cond, what: str, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.01)


def test_recorder_stores_runs_and_drops_bad_messages(topology, tmp_path):
    _, _, session = topology
    db = tmp_path / "runs.db"
    store = SqliteStore(db)
    rec = RunRecorder(session, store)
    time.sleep(0.3)  # subscriptions propagate through the router
    run = "r1"
    for i in range(10):
        pose = PoseRecord(i, i / 10, _T(0.1 * i) if i not in (0, 6) else None, "OK" if i not in (0, 6) else "LOST",
                          "" if i not in (0, 6) else "too few matches")  # fmt: skip
        _put(session, keys.poses(run), sm.pose_to_proto(run, pose))
    _put(session, keys.status(run), sm.status_to_proto(RunStatus(run, "OK", "", 10, 2, 2, 3, 9, 0.9)))
    _put(session, keys.keyframes(run), sm.map_message_to_proto(InitialMap(run, [_kf(0, 1, 0.1), _kf(1, 3, 0.3)], [_pt(p, p) for p in range(3)])))
    # bad messages on every key: garbage, wrong version, wrong type, run name that does not match the key
    session.put(keys.poses(run), b"\xff\xff\xff", encoding=codec.encoding_of(slam_pb2.Pose))
    session.put(keys.status(run), codec.encode(sm.pose_to_proto(run, PoseRecord(0, 0.0, None, "LOST")))[0],
                encoding="application/protobuf;hetslam.TrackerStatus/v2")  # fmt: skip
    session.put(keys.map_updates(run), b"{}", encoding="application/json")
    _put(session, keys.keyframes(run), sm.pose_to_proto(run, PoseRecord(0, 0.0, None, "LOST")))
    _put(session, keys.poses("other"), sm.pose_to_proto(run, PoseRecord(0, 0.0, None, "LOST")))
    bad_state = sm.pose_to_proto(run, PoseRecord(11, 1.1, None, "LOST"))
    bad_state.state = 0
    _put(session, keys.poses(run), bad_state)
    # ... and the recorder keeps going. The map update must come after the initial map it corrects:
    # the two keys have their own subscribers, so on a loaded box their order is not guaranteed.
    _wait(lambda: rec.received.get("keyframes", 0) >= 1, "the initial map", 15)
    rec.flush(5)
    upd = MapUpdate(run, 1, keyframes=[_kf(1, 3, 0.35)], points=[_pt(1, 10.0), _pt(7, 7.0)], removed_points=[2])
    _put(session, keys.map_updates(run), sm.map_message_to_proto(upd))
    _put(session, keys.keyframes(run), sm.map_message_to_proto(NewKeyFrame(run, _kf(2, 8, 0.8), {1: 2}, {1: 1})))
    _wait(lambda: sum(rec.received.values()) >= 14 and sum(rec.rejected.values()) >= 6, "all messages", 15)
    rec.flush(5)
    assert rec.received == {"poses": 10, "status": 1, "keyframes": 2, "map": 1}, rec.received
    assert rec.rejected[("poses", "MALFORMED")] == 3 and rec.rejected[("status", "WRONG_VERSION")] == 1
    assert rec.rejected[("map", "MALFORMED")] == 1 and rec.rejected[("keyframes", "MALFORMED")] == 1
    rec.close()
    store.close()

    with SqliteStore(db) as again:  # a restarted mapper finds everything
        poses = again.poses(run, posed_only=False)
        assert len(poses) == 10 and poses[6].reason == "too few matches" and np.allclose(poses[5].T_wc, _T(0.5))
        kfs = {k.kf_id: k for k in again.keyframes(run)}
        assert set(kfs) == {0, 1, 2} and np.allclose(kfs[1].T_wc, _T(0.35))  # T_cw on the wire, T_wc stored
        ids, xyz = again.map_points(run)
        assert ids.tolist() == [0, 1, 7] and xyz[1][0] == 10.0
        assert again.status(run).frames_lost == 2 and again.map_seq(run) == 1


def test_workers_endpoint_asks_the_workers_over_zenoh(topology, tmp_path):
    _, _, session = topology
    with WorkerPool(session, fallback=False) as pool:
        assert pool.wait_for_workers(1, 30.0) == 1
        pool.run_job(NormalizeJob(np.random.default_rng(0).uniform(0, 100, (50, 2)), None))
    store = SqliteStore(tmp_path / "empty.db")
    with TestClient(create_app(store, ZenohWorkers(session, timeout_s=2.0))) as client:
        (w,) = client.get("/workers").json()
        assert w["worker_id"] == "wr" and w["jobs_served"] >= 1 and w["mean_job_ms"] > 0
        assert w["devices"][0]["backend"] == "numpy" and w["status"] == "serving"
        text = client.get("/metrics").text
        assert "hetslam_workers 1" in text and 'hetslam_worker_jobs_served_total{worker="wr"}' in text
    store.close()


def test_api_process_serves_and_stops_on_sigterm(topology, tmp_path):
    tmp, endpoint, _ = topology
    db = tmp_path / "api.db"
    with SqliteStore(db) as s:
        s.put_pose("seen", PoseRecord(0, 0.0, _T(1.0), "OK"))
    port = free_port()
    api = Proc(["-m", "hetslam.api", "--db", str(db), "--port", str(port), "--connect", endpoint], tmp / "api.log")
    try:
        base = f"http://127.0.0.1:{port}"

        def up() -> bool:
            try:
                return httpx.get(f"{base}/health", timeout=1.0).status_code == 200
            except httpx.HTTPError:
                return False

        _wait(up, "the API to answer /health", 30)
        assert [r["run"] for r in httpx.get(f"{base}/runs").json()] == ["seen"]
        assert httpx.get(f"{base}/runs/seen/trajectory?format=kitti").text.startswith("1.000000000e+00 ")
        assert [w["worker_id"] for w in httpx.get(f"{base}/workers", timeout=5).json()] == ["wr"]
        assert httpx.get(f"{base}/runs/none/status").status_code == 404
    finally:
        code = api.stop()
    assert code == 0, api.log()
