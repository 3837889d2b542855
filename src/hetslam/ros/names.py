"""Topic and frame names of a run's ROS 2 output, and the Zenoh keys zenoh-bridge-ros2dds maps them
to (the bridge maps the ROS 2 topic /a/b to the Zenoh key a/b; docs/ros.md)."""

from __future__ import annotations

import re

from hetslam.errors import HetslamError

# The map frame is the world of the run: the first keyframe's camera, in the camera's optical axes
# (x right, y down, z forward), not REP 103's x forward, z up; docs/ros.md gives the static
# transform that shows it upright. The camera frame is optical as well (REP 103's *_optical_frame).
MAP_FRAME = "map"
CAMERA_FRAME = "camera"
STREAMS = ("pose", "path", "tf", "map_points")


def ros_token(run: str) -> str:
    """A run name as one ROS 2 name token: letters, digits and single underscores, not starting with
    a digit ("kitti07-000-159" -> "kitti07_000_159", "07" -> "run_07")."""
    token = re.sub(r"_+", "_", re.sub(r"[^A-Za-z0-9_]", "_", run)).strip("_") or "run"
    return f"run_{token}" if token[0].isdigit() else token


def run_topic(run: str, stream: str) -> str:
    """/hetslam/<run>/<pose | path | tf | map_points>"""
    if stream not in STREAMS:
        raise HetslamError(f"stream {stream!r} is not one of {', '.join(STREAMS)}")
    return f"/hetslam/{ros_token(run)}/{stream}"


def bridge_key(topic: str) -> str:
    """The Zenoh key zenoh-bridge-ros2dds uses for a ROS 2 topic: the name without its leading '/'."""
    key = topic.strip("/")
    if not key or "//" in key:
        raise HetslamError(f"topic {topic!r} is not a ROS 2 topic name")
    return key
