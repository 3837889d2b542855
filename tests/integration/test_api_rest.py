"""The REST API over a store filled with a synthetic run (FastAPI TestClient, no server process)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

pytest.importorskip("fastapi", reason="fastapi (the 'services' extra) is not installed")
pytest.importorskip("httpx", reason="httpx (the 'test' extra) is needed by fastapi.testclient")
from fastapi.testclient import TestClient  # noqa: E402

from hetslam.api import create_app  # noqa: E402
from hetslam.io.trajectory import read_trajectory  # noqa: E402
from hetslam.store import KeyframeRecord, PoseRecord, RunStatus, SqliteStore  # noqa: E402

N = 40


def _pose(i: int) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec([0.0, 0.02 * i, 0.0]).as_matrix()
    T[:3, 3] = [0.1 * i, 0.0, 0.5 * i]
    return T


def _fill(path) -> None:
    with SqliteStore(path) as s:
        recs = []
        for i in range(N):
            if i < 2:
                recs.append(PoseRecord(i, i / 10, None, "INITIALIZING", "waiting for parallax"))
            elif i == 20:
                recs.append(PoseRecord(i, i / 10, None, "LOST", "too few matches (12 < 15)"))
            else:
                recs.append(PoseRecord(i, i / 10, _pose(i), "OK", "", keyframe_id=i // 10 if i % 10 == 0 else -1))
        s.put_poses("synthetic", recs)
        s.put_keyframes("synthetic", [KeyframeRecord(k, 10 * k, k, _pose(10 * k)) for k in range(1, 4)])
        s.put_map_points("synthetic", np.arange(5), np.arange(15, dtype=float).reshape(5, 3))
        s.put_status(RunStatus("synthetic", "OK", "", frames_seen=N, frames_lost=1, keyframes=3, map_points=5, last_frame_index=N - 1, timestamp=3.9))
        s.put_poses("no-status", [PoseRecord(0, 0.0, None, "NOT_INITIALIZED", "not enough keypoints to start (80 <= 100)")])


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    path = tmp_path_factory.mktemp("api") / "runs.db"
    _fill(path)  # the writer has closed: the API reads a finished store, read-only
    store = SqliteStore(path, readonly=True)
    with TestClient(create_app(store)) as c:
        yield c
    store.close()


def test_runs(client):
    r = client.get("/runs")
    assert r.status_code == 200
    runs = {x["run"]: x for x in r.json()}
    assert set(runs) == {"synthetic", "no-status"}
    assert runs["synthetic"]["frames"] == N and runs["synthetic"]["posed_frames"] == N - 3
    assert runs["synthetic"]["keyframes"] == 3 and runs["synthetic"]["map_points"] == 5


@pytest.mark.parametrize("fmt", ["tum", "kitti", "euroc"])
def test_trajectory_text_formats_read_back(client, tmp_path, fmt):
    r = client.get(f"/runs/synthetic/trajectory?format={fmt}")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/plain")
    path = tmp_path / f"traj.{fmt}"
    path.write_text(r.text)
    stamps, T = read_trajectory(path, fmt)
    frames = [i for i in range(N) if i >= 2 and i != 20]
    assert len(T) == len(frames)
    assert np.allclose(T, np.stack([_pose(i) for i in frames]), atol=1e-6)
    if fmt != "kitti":
        assert np.allclose(stamps, [i / 10 for i in frames], atol=1e-6)


def test_trajectory_json_window_paging_and_keyframes(client):
    r = client.get("/runs/synthetic/trajectory", params={"format": "json", "t0": 1.0, "t1": 2.5, "limit": 5, "offset": 2})
    body = r.json()
    assert r.status_code == 200 and body["count"] == 5
    assert [p["frame_index"] for p in body["poses"]] == [12, 13, 14, 15, 16]
    assert np.allclose(body["poses"][0]["T_wc"], _pose(12))
    kf = client.get("/runs/synthetic/trajectory", params={"format": "json", "keyframes": "true"}).json()
    assert [p["keyframe_id"] for p in kf["poses"]] == [1, 2, 3] and kf["keyframes"] is True
    tum = client.get("/runs/synthetic/trajectory", params={"keyframes": True}).text.strip().splitlines()
    assert len(tum) == 3 and tum[0].startswith("1.000000 ")


def test_trajectory_json_all_frames_shows_why_a_frame_has_no_pose(client):
    body = client.get("/runs/synthetic/trajectory", params={"format": "json", "all_frames": True}).json()
    assert body["count"] == N
    lost = body["poses"][20]
    assert lost["state"] == "LOST" and lost["T_wc"] is None and "too few matches" in lost["reason"]


def test_keyframes_map_and_status(client):
    kf = client.get("/runs/synthetic/keyframes").json()
    assert kf["count"] == 3 and kf["keyframes"][0]["frame_index"] == 10
    m = client.get("/runs/synthetic/map").json()
    assert m["count"] == 5 and m["points"][1] == {"id": 1, "xyz": [3.0, 4.0, 5.0]}
    ply = client.get("/runs/synthetic/map?format=ply")
    assert ply.headers["content-type"].startswith("application/x-ply")
    lines = ply.text.splitlines()
    assert lines[0] == "ply" and "element vertex 5" in lines and lines[-1] == "12 13 14 4"
    st = client.get("/runs/synthetic/status").json()
    assert (st["state"], st["frames_seen"], st["frames_lost"], st["source"]) == ("OK", N, 1, "tracker")
    derived = client.get("/runs/no-status/status").json()
    assert derived["source"] == "store" and derived["state"] == "NOT_INITIALIZED"
    assert "not enough keypoints" in derived["reason"]


@pytest.mark.parametrize(
    "url",
    ["/runs/nope/trajectory", "/runs/nope/keyframes", "/runs/nope/map", "/runs/nope/status"],
)
def test_unknown_run_is_404_json(client, url):
    r = client.get(url)
    assert r.status_code == 404 and r.json() == {"detail": "unknown run 'nope'"}


@pytest.mark.parametrize(
    "params",
    [{"format": "csv"}, {"limit": 0}, {"offset": -1}, {"t0": "yesterday"}, {"keyframes": "maybe"}, {"t0": "nan"}],
)  # fmt: skip
def test_bad_parameters_are_422_json(client, params):
    r = client.get("/runs/synthetic/trajectory", params=params)
    assert r.status_code == 422, r.text
    assert "detail" in r.json()
    assert client.get("/runs/synthetic/map", params={"format": "obj"}).status_code == 422
    assert client.get("/runs/bad%2Fname/status").status_code in (404, 422)


def test_window_with_t0_after_t1_is_empty(client):
    r = client.get("/runs/synthetic/trajectory", params={"format": "json", "t0": 3, "t1": 1})
    assert r.status_code == 200 and r.json()["count"] == 0
    assert client.get("/runs/synthetic/keyframes", params={"t0": 3, "t1": 1}).json()["count"] == 0


def test_openapi_health_metrics_and_workers_without_zenoh(client):
    spec = client.get("/openapi.json").json()
    assert {"/runs", "/runs/{run}/trajectory", "/runs/{run}/map", "/workers", "/health", "/metrics"} <= set(spec["paths"])
    params = {p["name"] for p in spec["paths"]["/runs/{run}/trajectory"]["get"]["parameters"]}
    assert {"format", "keyframes", "t0", "t1", "limit", "offset"} <= params
    h = client.get("/health").json()
    assert h["status"] == "ok" and h["runs"] == 2 and h["zenoh"] == "not configured"
    w = client.get("/workers")
    assert w.status_code == 503 and "no Zenoh session" in w.json()["detail"]
    text = client.get("/metrics").text
    assert 'hetslam_run_frames{run="synthetic"} 40' in text
    assert 'hetslam_run_frames_lost{run="synthetic"} 1' in text
    assert 'hetslam_api_requests_total{route="/health",method="GET",status="200"} 1' in text
    assert "# TYPE hetslam_runs gauge" in text
