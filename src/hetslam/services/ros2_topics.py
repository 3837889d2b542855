"""ROS 2 topics through Zenoh (zenoh-bridge-ros2dds; docs/ros.md): a run's poses, path, tf and map
published as CDR-encoded ROS 2 messages on the keys the bridge maps to ROS 2 topics, and a ROS
camera's sensor_msgs/Image taken off the bridge as a run's frames.

    Zenoh key (put here)            ROS 2 topic (the bridge's)       type
    hetslam/<run>/pose              /hetslam/<run>/pose              geometry_msgs/PoseStamped (T_wc)
    hetslam/<run>/path              /hetslam/<run>/path              nav_msgs/Path
    hetslam/<run>/tf                /hetslam/<run>/tf                tf2_msgs/TFMessage (map -> camera)
    hetslam/<run>/map_points        /hetslam/<run>/map_points        sensor_msgs/PointCloud2 (map frame)

<run> is the run name as a ROS name token (hetslam.ros.names.ros_token). Opt-in: the tracker's and
the mapper's setting `ros2` (`--ros2`, HETSLAM_TRACKER_ROS2=true, `hetslam up --ros2`); it needs the
ros extra. Messages go out with Zenoh's default congestion control (DROP): a slow ROS consumer loses
messages, it never holds up tracking or mapping."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import numpy as np

from hetslam.errors import DatasetError, FrameError
from hetslam.ros import messages as rm
from hetslam.ros.extra import require_ros_extra
from hetslam.ros.names import bridge_key, run_topic

# the Path grows with the run and so does its CDR: at most one per second of frame time (and per keyframe)
PATH_PERIOD_S = 1.0


def ros2_key(run: str, stream: str) -> str:
    return bridge_key(run_topic(run, stream))


def _put(session, key: str, msg) -> None:
    import zenoh

    session.put(key, rm.serialize(msg), encoding=zenoh.Encoding.APPLICATION_CDR)


class Ros2PosePublisher:
    """The tracker's side: per posed frame a PoseStamped and a TFMessage, and the Path so far (every
    PATH_PERIOD_S of frame time, and for every keyframe). Poses as the tracker publishes them (raw:
    the store's trajectory later places frames on their keyframes' corrected poses)."""

    def __init__(self, session, run: str):
        require_ros_extra("publishing ROS 2 topics (ros2)")
        self.session = session
        self.keys = {s: ros2_key(run, s) for s in ("pose", "path", "tf")}
        self._poses: dict[int, tuple[float, np.ndarray]] = {}  # frame index -> (stamp, T_wc)
        self._last_path_stamp = -np.inf
        self._lock = threading.Lock()
        self.published = 0

    def publish(self, rec) -> None:
        """rec: a hetslam.store.records.PoseRecord; frames without a pose publish nothing."""
        if rec.T_wc is None:
            return
        stamp, T = float(rec.timestamp), np.asarray(rec.T_wc, np.float64)
        _put(self.session, self.keys["pose"], rm.pose_stamped(stamp, T))
        _put(self.session, self.keys["tf"], rm.tf_message(stamp, T))
        with self._lock:
            self._poses[int(rec.frame_index)] = (stamp, T)
            due = rec.keyframe_id >= 0 or stamp - self._last_path_stamp >= PATH_PERIOD_S
            if due:
                self._last_path_stamp = stamp
                ordered = [self._poses[i] for i in sorted(self._poses)]
        self.published += 1
        if due:
            _put(self.session, self.keys["path"], rm.path_msg([s for s, _ in ordered], [T for _, T in ordered],
                                                              seconds=stamp))


class Ros2MapPublisher:
    """The mapper's side: the run's map points (ordered by id) as one PointCloud2 per map update."""

    def __init__(self, session, run: str):
        require_ros_extra("publishing ROS 2 topics (ros2)")
        self.session = session
        self.key = ros2_key(run, "map_points")
        self.published = 0

    def publish(self, the_map) -> None:
        """Call with the map held (the mapper's emit is): reads its points and newest keyframe's stamp."""
        pts = the_map.points
        ids = sorted(pts)
        xyz = np.array([pts[i].pos for i in ids], np.float64).reshape(-1, 3)
        stamp = max((kf.timestamp for kf in the_map.keyframes.values()), default=0.0)
        _put(self.session, self.key, rm.point_cloud2(stamp, xyz))
        self.published += 1


class Ros2ImageSource:
    """sensor_msgs/Image (or CompressedImage) of a ROS 2 topic, as zenoh-bridge-ros2dds puts it on
    Zenoh (key = the topic without its leading '/'), as (index, header stamp, gray) frames: the
    newest sample wins (a camera does not wait: a sample replaced before it was taken is counted in
    `replaced`); the stream ends when no sample came for idle_s (first_timeout_s for the first)."""

    def __init__(self, session, topic: str, compressed: bool = False, idle_s: float = 10.0,
                 first_timeout_s: float = 60.0):
        require_ros_extra(f"--ros2-in {topic}")
        self.topic, self.key = topic, bridge_key(topic)
        self.msgtype = rm.COMPRESSED_IMAGE if compressed else rm.IMAGE
        self.idle_s, self.first_timeout_s = idle_s, first_timeout_s
        self._cond = threading.Condition()
        self._latest: bytes | None = None
        self.received = self.replaced = 0
        self._sub = session.declare_subscriber(self.key, self._on_sample)

    def _on_sample(self, sample) -> None:
        data = bytes(sample.payload.to_bytes())
        with self._cond:
            self.received += 1
            self.replaced += self._latest is not None
            self._latest = data
            self._cond.notify_all()

    def _take(self, timeout_s: float) -> bytes | None:
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self._latest is None:
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(left)
            data, self._latest = self._latest, None
            return data

    def frames(self) -> Iterator:
        """(index, timestamp, image) as hetslam.services.feed.source_frames yields them; a sample
        that does not decode is a FrameError (the feed counts and skips it)."""
        index = 0
        try:
            while True:
                data = self._take(self.first_timeout_s if index == 0 else self.idle_s)
                if data is None:
                    if index == 0:
                        raise DatasetError(f"--ros2-in {self.topic}: no {self.msgtype} on Zenoh key {self.key} within "
                                           f"{self.first_timeout_s:.0f} s (is zenoh-bridge-ros2dds connected?)")
                    return
                try:
                    msg = rm.deserialize(data, self.msgtype)
                    image = rm.image_to_gray(msg, self.msgtype, self.topic)
                except FrameError as exc:
                    yield exc
                    continue
                except DatasetError:
                    raise
                except Exception as exc:  # CDR that is not this type
                    yield FrameError(f"{self.topic}: not a {self.msgtype} in CDR ({type(exc).__name__}: {exc})")
                    continue
                yield index, rm.stamp_seconds(msg.header.stamp), image
                index += 1
        finally:
            self.close()

    def close(self) -> None:
        sub, self._sub = self._sub, None
        if sub is not None:
            sub.undeclare()
