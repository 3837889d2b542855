"""A run as a rosbag2 (MCAP by default, sqlite3 on request), openable by Foxglove and `ros2 bag play`:

    /tf                          tf2_msgs/TFMessage       per frame: map -> camera (T_wc)
    /hetslam/<run>/pose          geometry_msgs/PoseStamped per frame (T_wc, frame map)
    /hetslam/<run>/path          nav_msgs/Path            once, at the last frame: every pose
    /hetslam/<run>/map_points    sensor_msgs/PointCloud2  once, at the last frame: the final map

The poses are the ones trajectory.tum holds (each frame on its keyframe's final pose); every
message's log time is its stamp. Written by rosbags' Writer (rosbag2 version 8)."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

from hetslam.errors import HetslamError
from hetslam.ros import messages as rm
from hetslam.ros.extra import require_ros_extra, typestore
from hetslam.ros.names import run_topic

STORAGES = ("mcap", "sqlite3")


def check_bag_target(path: str | os.PathLike) -> None:
    """A rosbag2 is written into a new folder (as `ros2 bag record -o`): refuse an existing one."""
    require_ros_extra("--rosbag2")
    if Path(path).exists():
        raise HetslamError(f"--rosbag2 {path}: exists; a rosbag2 is written into a new folder (as ros2 bag record -o)")


def write_rosbag2(path: str | os.PathLike, run: str, stamps, poses, points_xyz, storage: str = "mcap") -> Path:
    """Write the run's messages (module docstring) into the new rosbag2 folder `path`; -> path."""
    require_ros_extra("writing a rosbag2")
    from rosbags.rosbag2 import StoragePlugin, Writer

    if storage not in STORAGES:
        raise HetslamError(f"rosbag2 storage {storage!r} is not one of {', '.join(STORAGES)}")
    path = Path(path)
    check_bag_target(path)
    stamps = np.asarray(stamps, np.float64).reshape(-1)
    poses = np.asarray(poses, np.float64).reshape(-1, 4, 4)
    ts = typestore()
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=8, storage_plugin=plugin) as writer:
        conns = {
            "tf": writer.add_connection("/tf", rm.TF_MESSAGE, typestore=ts),
            "pose": writer.add_connection(run_topic(run, "pose"), rm.POSE_STAMPED, typestore=ts),
            "path": writer.add_connection(run_topic(run, "path"), rm.PATH, typestore=ts),
            "map_points": writer.add_connection(run_topic(run, "map_points"), rm.POINT_CLOUD2, typestore=ts),
        }

        def put(name: str, seconds: float, msg) -> None:
            writer.write(conns[name], int(round(seconds * 1e9)), rm.serialize(msg))

        for s, T in zip(stamps, poses):
            put("tf", s, rm.tf_message(s, T))
            put("pose", s, rm.pose_stamped(s, T))
        end = float(stamps[-1]) if len(stamps) else 0.0
        put("path", end, rm.path_msg(stamps, poses, seconds=end))
        put("map_points", end, rm.point_cloud2(end, points_xyz))
    return path


def rosbag2_mcap_bytes(run: str, stamps, poses, points_xyz) -> bytes:
    """The MCAP file of write_rosbag2 (one file: Foxglove, `ros2 bag play FILE.mcap` and rosbags open
    it without the folder's metadata.yaml)."""
    with tempfile.TemporaryDirectory(prefix="hetslam-rosbag2-") as tmp:
        bag = write_rosbag2(Path(tmp) / "bag", run, stamps, poses, points_xyz, "mcap")
        (mcap,) = bag.glob("*.mcap")
        return mcap.read_bytes()


def read_rosbag2(path: str | os.PathLike) -> dict:
    """A bag written here, read back with rosbags: {"pose": (stamps, T_wc), "tf": (stamps, T_wc),
    "path": [(stamps, T_wc)], "map_points": [(N,3)], "topics": {topic: msgtype}}."""
    require_ros_extra("reading a rosbag2")
    from rosbags.highlevel import AnyReader

    out: dict = {"pose": ([], []), "tf": ([], []), "path": [], "map_points": [], "topics": {}, "frames": set()}
    with AnyReader([Path(path)], default_typestore=typestore()) as reader:
        out["topics"] = {c.topic: c.msgtype for c in reader.connections}
        for conn, _, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.msgtype == rm.POSE_STAMPED:
                out["pose"][0].append(rm.stamp_seconds(msg.header.stamp))
                out["pose"][1].append(rm.pose_to_matrix(msg.pose))
                out["frames"].add(msg.header.frame_id)
            elif conn.msgtype == rm.TF_MESSAGE:
                for tr in msg.transforms:
                    out["tf"][0].append(rm.stamp_seconds(tr.header.stamp))
                    out["tf"][1].append(rm.transform_to_matrix(tr.transform))
                    out["frames"].add(f"{tr.header.frame_id}->{tr.child_frame_id}")
            elif conn.msgtype == rm.PATH:
                out["path"].append(([rm.stamp_seconds(p.header.stamp) for p in msg.poses],
                                    np.array([rm.pose_to_matrix(p.pose) for p in msg.poses]).reshape(-1, 4, 4)))
            elif conn.msgtype == rm.POINT_CLOUD2:
                out["map_points"].append(rm.cloud_xyz(msg))
    for key in ("pose", "tf"):
        out[key] = (np.array(out[key][0]), np.array(out[key][1]).reshape(-1, 4, 4))
    return out
