"""A dataset's frames as a ROS 2 bag of camera messages (what a camera driver records): Image
(mono8, rgb8, bgr8) or CompressedImage (png, jpeg) on one topic, with a CameraInfo beside it. For
the tests (a bag from the KITTI subset) and for replaying a dataset into ROS tools."""

from __future__ import annotations

import os
from pathlib import Path

from hetslam.errors import HetslamError
from hetslam.ros import messages as rm
from hetslam.ros.extra import require_ros_extra, typestore

IMAGE_KINDS = ("mono8", "rgb8", "bgr8", "png", "jpeg")


def write_image_bag(frames, path: str | os.PathLike, topic: str = "/camera/image_raw", kind: str = "mono8",
                    storage: str = "mcap", camera=None, camera_info_topic: str | None = None,
                    jpeg_quality: int = 95) -> Path:
    """frames: (timestamp, gray image) pairs; kind: an Image encoding (mono8 | rgb8 | bgr8) or a
    CompressedImage format (png | jpeg); camera: a PinholeCamera whose CameraInfo goes on
    camera_info_topic (default: the topic's sibling camera_info) with every frame, or None (no CameraInfo)."""
    require_ros_extra("writing a ROS bag")
    from rosbags.rosbag2 import StoragePlugin, Writer

    if kind not in IMAGE_KINDS:
        raise HetslamError(f"image kind {kind!r} is not one of {', '.join(IMAGE_KINDS)}")
    ts = typestore()
    compressed = kind in ("png", "jpeg")
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    info_topic = camera_info_topic or topic.rsplit("/", 1)[0] + "/camera_info"
    with Writer(Path(path), version=8, storage_plugin=plugin) as writer:
        image_conn = writer.add_connection(topic, rm.COMPRESSED_IMAGE if compressed else rm.IMAGE, typestore=ts)
        info_conn = writer.add_connection(info_topic, rm.CAMERA_INFO, typestore=ts) if camera is not None else None
        for stamp, gray in frames:
            t_ns = int(round(stamp * 1e9))
            msg = (rm.compressed_image_message(stamp, gray, kind, jpeg_quality) if compressed
                   else rm.image_message(stamp, gray, kind))
            writer.write(image_conn, t_ns, rm.serialize(msg))
            if info_conn is not None:
                info = rm.camera_info_message(stamp, camera.fx, camera.fy, camera.cx, camera.cy, gray.shape[1],
                                              gray.shape[0], camera.dist)
                writer.write(info_conn, t_ns, rm.serialize(info))
    return Path(path)
