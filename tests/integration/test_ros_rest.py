"""GET /runs/{run}/trajectory?format=rosbag2: an MCAP file that rosbags reads back with the poses
of format=tum and the store's map points (FastAPI TestClient over a synthetic store)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

pytest.importorskip("fastapi", reason="fastapi (the 'services' extra) is not installed")
pytest.importorskip("httpx", reason="httpx (the 'test' extra) is needed by fastapi.testclient")
pytest.importorskip("rosbags", reason="rosbags (the 'ros' extra) is not installed")
from fastapi.testclient import TestClient  # noqa: E402

from hetslam.api import create_app  # noqa: E402
from hetslam.io.trajectory import read_trajectory  # noqa: E402
from hetslam.ros import extra  # noqa: E402
from hetslam.ros.bag_output import read_rosbag2  # noqa: E402
from hetslam.store import KeyframeRecord, PoseRecord, SqliteStore  # noqa: E402

N = 30


def _pose(i: int) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec([0.01 * i, 0.03 * i, 0.0]).as_matrix()
    T[:3, 3] = [0.1 * i, -0.02 * i, 0.5 * i]
    return T


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    path = tmp_path_factory.mktemp("api") / "runs.db"
    with SqliteStore(path) as s:
        s.put_poses("ros-run", [PoseRecord(i, 100 + i / 10, _pose(i) if i != 7 else None, "OK" if i != 7 else "LOST",
                                           keyframe_id=i // 10 if i % 10 == 0 else -1) for i in range(N)])
        s.put_keyframes("ros-run", [KeyframeRecord(k, 10 * k, 100 + k, _pose(10 * k)) for k in range(3)])
        s.put_map_points("ros-run", np.arange(50), np.random.default_rng(0).normal(size=(50, 3)))
    store = SqliteStore(path, readonly=True)
    with TestClient(create_app(store)) as c:
        yield c
    store.close()


@pytest.mark.parametrize("keyframes", [False, True])
def test_rosbag2_download_reads_back_as_the_tum_poses(client, tmp_path, keyframes):
    r = client.get("/runs/ros-run/trajectory", params={"format": "rosbag2", "keyframes": keyframes})
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "application/x-mcap" and r.content[:5] == b"\x89MCAP"
    (tmp_path / "run.mcap").write_bytes(r.content)
    got = read_rosbag2(tmp_path / "run.mcap")
    (tmp_path / "run.tum").write_text(client.get("/runs/ros-run/trajectory",
                                                 params={"format": "tum", "keyframes": keyframes}).text)
    stamps, T = read_trajectory(tmp_path / "run.tum")
    assert len(stamps) == (3 if keyframes else N - 1)
    assert got["topics"]["/hetslam/ros_run/pose"] == "geometry_msgs/msg/PoseStamped"
    np.testing.assert_allclose(got["pose"][0], stamps, atol=1e-6)
    np.testing.assert_allclose(got["pose"][1], T, atol=2e-6)
    np.testing.assert_allclose(got["tf"][1], T, atol=2e-6)
    np.testing.assert_allclose(got["path"][0][1], T, atol=2e-6)
    np.testing.assert_allclose(got["map_points"][0], np.random.default_rng(0).normal(size=(50, 3)), atol=1e-6)
    # as ros2 bag record writes MCAP (what Foxglove and ros2 bag play expect): CDR messages, .msg schemas
    from rosbags.highlevel import AnyReader

    with AnyReader([tmp_path / "run.mcap"]) as reader:
        assert {(c.ext.serialization_format, c.msgdef.format.name) for c in reader.connections} == {("cdr", "MSG")}


def test_rosbag2_without_the_extra_says_what_to_install(client, monkeypatch):
    monkeypatch.setattr(extra.importlib.util, "find_spec", lambda name: None)
    r = client.get("/runs/ros-run/trajectory", params={"format": "rosbag2"})
    assert r.status_code == 501 and "pip install 'hetslam[ros]'" in r.json()["detail"]
