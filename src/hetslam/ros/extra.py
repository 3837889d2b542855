"""The ros extra (`pip install 'hetslam[ros]'`: rosbags, pure Python, no ROS install): whether it is
installed, the one line that says so, and the message types of the ROS 2 distribution used."""

from __future__ import annotations

import importlib.util
from functools import lru_cache

from hetslam.errors import HetslamError

INSTALL = "pip install 'hetslam[ros]'"
# Humble's message definitions (the LTS most users run). The messages used here (sensor_msgs,
# geometry_msgs, nav_msgs, tf2_msgs) have the same definitions and hashes from Humble to Jazzy.
ROS2_DISTRO = "ROS2_HUMBLE"


class RosExtraMissing(HetslamError):
    """A ROS feature was asked for where rosbags is not installed."""


def ros_extra_missing() -> bool:
    try:
        return importlib.util.find_spec("rosbags") is None
    except ModuleNotFoundError:
        return True


def require_ros_extra(what: str) -> None:
    """Raise RosExtraMissing (one line: what needs it, what to install)."""
    if ros_extra_missing():
        raise RosExtraMissing(f"{what} needs the ros extra (rosbags not installed): {INSTALL}")


@lru_cache(maxsize=1)
def typestore():
    """rosbags' typestore of the ROS 2 messages (the CDR serializer and deserializer)."""
    require_ros_extra("ROS messages")
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(getattr(Stores, ROS2_DISTRO))
