"""Live ROS 2 topics through Zenoh, as zenoh-bridge-ros2dds carries them (the bridge and ROS are not
run here): a real topology (router, mapper, tracker, REST API as processes on loopback) with `ros2`
on publishes CDR messages on hetslam/<run>/pose | tf | path | map_points; taken off those keys and
decoded with rosbags' typestore (an independent CDR implementation) they equal the run's poses and
map (the run fed from a ROS 2 bag: feed BAG --topic); and sensor_msgs/Image put on a camera
topic's key becomes a run's frames (feed --ros2-in)."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from needs import import_or_skip

import_or_skip("zenoh", "zenoh", "eclipse-zenoh (the 'services' extra) is not installed")
httpx = pytest.importorskip("httpx", reason="httpx is not installed")
pytest.importorskip("rosbags", reason="rosbags (the 'ros' extra) is not installed")

from hetslam.io import open_dataset  # noqa: E402
from hetslam.ros import messages as rm  # noqa: E402
from hetslam.ros.bag_images import write_image_bag  # noqa: E402
from hetslam.services.feed import feed  # noqa: E402
from hetslam.services.topology import Topology  # noqa: E402

pytestmark = pytest.mark.slow
RUN, TOKEN = "kitti-ros", "kitti_ros"  # the run and its ROS 2 name token
N = 40
CAMERA_TOPIC = "/kitti/camera/image_raw"


@pytest.fixture(scope="module")
def world(kitti07, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ros2-zenoh")
    topo = Topology(tmp / "topo", workers=0, router_port=0, api_port=0, settings="KITTI04-12",
                    tracker_args=("--ros2",), mapper_args=("--ros2",))
    try:
        topo.start()
        session = topo.session()
        try:
            yield {"topo": topo, "session": session, "api": httpx.Client(base_url=topo.api_url, timeout=30),
                   "kitti": kitti07}
        finally:
            session.close()
    finally:
        topo.stop()


class _Taken:
    """CDR samples of some keys, as a ROS 2 subscriber behind the bridge would get them."""

    def __init__(self, session, keys):
        self.samples: dict[str, list[bytes]] = {k: [] for k in keys}
        self._lock = threading.Lock()
        self._subs = [session.declare_subscriber(k, self._on) for k in keys]

    def _on(self, sample):
        with self._lock:
            self.samples[str(sample.key_expr)].append(bytes(sample.payload.to_bytes()))

    def decoded(self, key, msgtype):
        with self._lock:
            return [rm.deserialize(b, msgtype) for b in self.samples[key]]

    def close(self):
        for s in self._subs:
            s.undeclare()


def test_published_ros2_messages_decode_to_the_runs_poses_and_map(world, tmp_path):
    # the frames come from a ROS 2 bag (hetslam feed BAG --topic): its header stamps are the run's
    ds = open_dataset(world["kitti"])
    bag = write_image_bag(((ds[i].timestamp, ds[i].image) for i in range(N)), tmp_path / "bag", topic=CAMERA_TOPIC)
    keys = {s: f"hetslam/{TOKEN}/{s}" for s in ("pose", "tf", "path", "map_points")}
    taken = _Taken(world["session"], list(keys.values()))
    try:
        summary = feed(world["session"], str(bag), RUN, rate="max", topic=CAMERA_TOPIC)
        assert summary.sent == N
        api = world["api"]
        # the mapper's last updates (and their clouds) reach the store and the subscriber
        deadline, last = time.monotonic() + 60, None
        while time.monotonic() < deadline:
            clouds = taken.decoded(keys["map_points"], rm.POINT_CLOUD2)
            n_store = api.get(f"/runs/{RUN}/map").json()["count"]
            state = (len(clouds), n_store)
            if clouds and clouds[-1].width == n_store and state == last:
                break
            last = state
            time.sleep(1.5)
        raw = [p for p in api.get(f"/runs/{RUN}/trajectory", params={"format": "json", "raw": True}).json()["poses"]]
        store_xyz = np.array([p["xyz"] for p in api.get(f"/runs/{RUN}/map").json()["points"]])
    finally:
        taken.close()

    by_stamp = {round(p["timestamp"], 6): np.array(p["T_wc"]) for p in raw}
    assert set(by_stamp) <= {round(t, 6) for t in ds.timestamps[:N]}
    poses = taken.decoded(keys["pose"], rm.POSE_STAMPED)
    assert len(poses) == len(raw) >= N - 10  # one per posed frame (the reference frame's comes late)
    for m in poses:
        assert m.header.frame_id == "map"
        np.testing.assert_allclose(rm.pose_to_matrix(m.pose), by_stamp[round(rm.stamp_seconds(m.header.stamp), 6)],
                                   atol=1e-9)
    tfs = [m.transforms[0] for m in taken.decoded(keys["tf"], rm.TF_MESSAGE)]
    assert len(tfs) == len(raw) and {(t.header.frame_id, t.child_frame_id) for t in tfs} == {("map", "camera")}
    for t in tfs:
        np.testing.assert_allclose(rm.transform_to_matrix(t.transform), by_stamp[round(rm.stamp_seconds(t.header.stamp), 6)],
                                   atol=1e-9)
    paths = taken.decoded(keys["path"], rm.PATH)
    assert paths, "no Path"
    last_path = paths[-1]
    assert len(last_path.poses) >= len(raw) - 12  # at most a second (10 frames) behind
    for p in last_path.poses:
        np.testing.assert_allclose(rm.pose_to_matrix(p.pose), by_stamp[round(rm.stamp_seconds(p.header.stamp), 6)],
                                   atol=1e-9)
    cloud = taken.decoded(keys["map_points"], rm.POINT_CLOUD2)[-1]
    assert cloud.header.frame_id == "map" and len(store_xyz) > 500
    np.testing.assert_allclose(rm.cloud_xyz(cloud), store_xyz, rtol=1e-6, atol=1e-5)  # float32 in the cloud


def test_ros2_camera_images_through_the_bridge_keys_become_a_runs_frames(world):
    ds = open_dataset(world["kitti"])
    sent_stamps, tracked = [], threading.Event()

    def camera():  # what zenoh-bridge-ros2dds puts on Zenoh for a ROS 2 camera's sensor_msgs/Image
        time.sleep(1.0)  # the feed's subscriber is declared
        for i in range(N):
            f = ds[i]
            msg = rm.image_message(1000.0 + f.timestamp, f.image, "bgr8" if i % 2 else "mono8")
            tracked.clear()
            world["session"].put(CAMERA_TOPIC.lstrip("/"), rm.serialize(msg))
            sent_stamps.append(1000.0 + f.timestamp)
            # this camera waits for the frame's pose, so that no frame is replaced before the feed
            # takes it (a real one does not wait: the newest image wins, docs/ros.md) and the run
            # tracks every frame as the folder's run does
            tracked.wait(60)

    t = threading.Thread(target=camera, daemon=True)
    t.start()
    run = "kitti-ros-in"
    summary = feed(world["session"], f"ros2:{CAMERA_TOPIC}", run, rate="max",
                   ros2_in=dict(topic=CAMERA_TOPIC, idle_s=5.0, first_timeout_s=30.0),
                   progress=lambda *_: tracked.set())
    t.join(10)
    assert summary.sent == N and summary.bad_frames == 0, summary
    time.sleep(1.0)
    frames = world["api"].get(f"/runs/{run}/trajectory", params={"format": "json", "raw": True,
                                                                 "all_frames": True}).json()["poses"]
    assert len(frames) == N
    np.testing.assert_allclose([f["timestamp"] for f in frames], sent_stamps, atol=1e-6)  # the header stamps
    ok = [f["frame_index"] for f in frames if f["state"] == "OK"]
    assert len(ok) >= N - 10 and ok[-1] == N - 1, [(f["state"], f["reason"]) for f in frames]
