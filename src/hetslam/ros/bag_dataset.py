"""A ROS bag as a dataset: ROS 1 (.bag) and ROS 2 (a rosbag2 folder, or its .mcap / .db3 file) read
with rosbags' AnyReader; one image topic (sensor_msgs/Image or CompressedImage) is the sequence.

- timestamps: the messages' header stamps (a camera driver's capture time); when a stamp is zero
  (drivers that leave it unset) every frame takes its receive (log) time instead;
- camera: the first message of a sensor_msgs/CameraInfo topic (--camera-info, else the image
  topic's sibling <namespace>/camera_info, else the bag's only CameraInfo topic) gives the settings
  fields the settings file lacks (hetslam.io.settings.load_settings' camera_fallback);
- an unsupported topic, type or encoding is a DatasetError at open (one line: topic and field), not
  a run that skips every frame."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from hetslam.errors import DatasetError, FrameError, SettingsError
from hetslam.io.datasets import Dataset
from hetslam.ros.extra import require_ros_extra
from hetslam.ros import messages as rm

BAG_SUFFIXES = (".bag", ".mcap", ".db3")


def is_bag(path: str | os.PathLike) -> bool:
    """A ROS 1 bag, a rosbag2 storage file, or a rosbag2 folder (metadata.yaml)."""
    p = Path(path)
    return (p.is_file() and p.suffix.lower() in BAG_SUFFIXES) or (p.is_dir() and (p / "metadata.yaml").is_file())


def _reader(path: Path):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    try:
        # ROS 1 bags carry their definitions; a rosbag2 without them is read with Humble's
        reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except Exception as exc:  # AnyReaderError, and the storages' own (sqlite3, mcap) errors
        raise DatasetError(f"{path}: cannot open as a ROS bag ({type(exc).__name__}: {exc})") from None
    return reader


def _topics_line(reader, types=None) -> str:
    rows = sorted({(c.topic, c.msgtype) for c in reader.connections if types is None or c.msgtype in types})
    return ", ".join(f"{t} ({m})" for t, m in rows) or "none"


class BagDataset(Dataset):
    layout = "rosbag"

    def __init__(self, path: str | os.PathLike, topic: str, camera_info_topic: str | None = None):
        require_ros_extra(f"reading the ROS bag {path}")
        path = Path(path)
        super().__init__(path, np.zeros(0))
        self.topic = topic
        self._reader = _reader(path)
        try:
            self._index(path, topic)
            self.camera_info_topic, self.camera_settings = self._camera(camera_info_topic)
        except BaseException:
            self.close()
            raise
        self._pos, self._messages = 0, None

    def _index(self, path: Path, topic: str) -> None:
        conns = [c for c in self._reader.connections if c.topic == topic]
        if not conns:
            raise DatasetError(f"{path}: topic {topic}: not in the bag (image topics: "
                               f"{_topics_line(self._reader, rm.IMAGE_TYPES)}; all: {_topics_line(self._reader)})")
        types = {c.msgtype for c in conns}
        if len(types) > 1 or not types <= set(rm.IMAGE_TYPES):
            raise DatasetError(f"{path}: topic {topic}: type {', '.join(sorted(types))} is not an image "
                               f"(supported: {', '.join(rm.IMAGE_TYPES)})")
        self.msgtype = types.pop()
        self._conns = conns
        log_ns, stamps = [], []
        for i, (conn, t_ns, raw) in enumerate(self._reader.messages(connections=conns)):
            msg = self._reader.deserialize(raw, conn.msgtype)
            if i == 0:
                rm.check_image_message(msg, conn.msgtype, f"{path}: topic {topic}")
            log_ns.append(t_ns)
            stamps.append(rm.stamp_seconds(msg.header.stamp))
        if not log_ns:
            raise DatasetError(f"{path}: topic {topic}: no messages")
        self.log_ns = np.asarray(log_ns, np.int64)
        header = np.asarray(stamps, np.float64)
        self.timestamp_source = "header.stamp" if np.all(header > 0) else "receive time"
        self.timestamps = header if self.timestamp_source == "header.stamp" else self.log_ns * 1e-9

    def _camera(self, requested: str | None) -> tuple[str | None, dict | None]:
        infos = sorted({c.topic for c in self._reader.connections if c.msgtype == rm.CAMERA_INFO})
        if requested is not None:
            if requested not in infos:
                raise DatasetError(f"{self.root}: camera info topic {requested}: not in the bag "
                                   f"(sensor_msgs/msg/CameraInfo topics: {', '.join(infos) or 'none'})")
            chosen = requested
        else:
            sibling = self.topic.rsplit("/", 1)[0] + "/camera_info"
            chosen = sibling if sibling in infos else (infos[0] if len(infos) == 1 else None)
        if chosen is None:
            return None, None
        conns = [c for c in self._reader.connections if c.topic == chosen]
        for conn, _, raw in self._reader.messages(connections=conns):
            return chosen, rm.camera_settings_from_info(self._reader.deserialize(raw, conn.msgtype), chosen)
        raise DatasetError(f"{self.root}: camera info topic {chosen}: no messages")

    def missing_camera_error(self, settings_path, key: str) -> SettingsError:
        """The one-line error when neither the settings file nor the bag gives a camera field."""
        return SettingsError(
            f"{self.root}: topic {self.topic}: no sensor_msgs/msg/CameraInfo in the bag (looked for "
            f"{self.topic.rsplit('/', 1)[0]}/camera_info or the only CameraInfo topic; pass --camera-info TOPIC) "
            f"and {settings_path}: {key}: missing; put the camera into the settings file or record camera_info")

    def _load(self, index: int) -> tuple[np.ndarray, Path]:
        if self._messages is None or index != self._pos:
            # random access: restart at the message's log time, skip the earlier ones of that time
            t = int(self.log_ns[index])
            skip = int(np.count_nonzero(self.log_ns[:index] == t))
            self._messages = self._reader.messages(connections=self._conns, start=t)
            for _ in range(skip):
                next(self._messages)
        self._pos = index + 1
        try:
            conn, _, raw = next(self._messages)
        except StopIteration:
            raise FrameError(f"{self.root}: topic {self.topic}: message {index} is gone (the bag changed?)") from None
        msg = self._reader.deserialize(raw, conn.msgtype)
        return rm.image_to_gray(msg, conn.msgtype, self.topic), self.root

    def close(self) -> None:
        reader = getattr(self, "_reader", None)
        if reader is not None:
            self._reader = None
            reader.close()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass


def open_bag(path: str | os.PathLike, topic: str | None, camera_info_topic: str | None = None) -> BagDataset:
    if not topic:
        require_ros_extra(f"reading the ROS bag {path}")
        reader = _reader(Path(path))
        try:
            line = _topics_line(reader, rm.IMAGE_TYPES)
        finally:
            reader.close()
        raise DatasetError(f"{path}: a ROS bag: pass --topic IMAGE_TOPIC (image topics: {line})")
    return BagDataset(path, topic, camera_info_topic)
