"""ROS bags as datasets (hetslam.ros.bag_dataset): ROS 1 and ROS 2 (MCAP, sqlite3) bags written here
with rosbags' writers, read back frame for frame; the one-line errors; CameraInfo as settings."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("rosbags", reason="rosbags (the 'ros' extra) is not installed")

from hetslam.camera.pinhole import PinholeCamera  # noqa: E402
from hetslam.errors import DatasetError, SettingsError  # noqa: E402
from hetslam.io import find_settings, load_settings, open_dataset  # noqa: E402
from hetslam.ros import messages as rm  # noqa: E402
from hetslam.ros.bag_dataset import is_bag  # noqa: E402
from hetslam.ros.bag_images import write_image_bag  # noqa: E402
from hetslam.system.run import load_dataset_settings  # noqa: E402

CAM = PinholeCamera(fx=500.0, fy=501.0, cx=40.0, cy=30.5, width=80, height=60, dist=(0.01, 0.0, 0.0, 0.0, 0.0))
NO_CAMERA_SETTINGS = """%YAML:1.0
Camera.fps: 10.0
ORBextractor.nFeatures: 1000
ORBextractor.scaleFactor: 1.2
ORBextractor.nLevels: 8
ORBextractor.iniThFAST: 20
ORBextractor.minThFAST: 7
"""


def _frames(n=6):
    rng = np.random.default_rng(0)
    return [(100.0 + 0.1 * i, rng.integers(0, 256, (60, 80), dtype=np.uint8)) for i in range(n)]


@pytest.mark.parametrize("storage,kind", [("mcap", "mono8"), ("sqlite3", "bgr8"), ("mcap", "png"), ("sqlite3", "rgb8")])
def test_ros2_bag_reads_back_frame_for_frame(tmp_path, storage, kind):
    frames = _frames()
    bag = write_image_bag(frames, tmp_path / "bag", kind=kind, storage=storage, camera=CAM)
    assert is_bag(bag)
    ds = open_dataset(bag, topic="/camera/image_raw")
    assert len(ds) == 6 and ds.layout == "rosbag" and ds.timestamp_source == "header.stamp"
    np.testing.assert_allclose(ds.timestamps, [t for t, _ in frames], atol=1e-9)
    for f, (t, img) in zip(ds, frames):
        np.testing.assert_array_equal(f.image, img)
    np.testing.assert_array_equal(ds[2].image, frames[2][1])  # random access after the end
    np.testing.assert_array_equal(ds[3].image, frames[3][1])
    assert ds.image_size == (80, 60) and ds.camera_info_topic == "/camera/camera_info"
    assert ds.camera_settings["Camera.fy"] == 501.0 and ds.camera_settings["Camera.k1"] == 0.01
    # the storage file alone opens as well (ros2 bag record's .mcap / .db3)
    (single,) = [p for p in bag.iterdir() if p.suffix in (".mcap", ".db3")]
    assert len(open_dataset(single, topic="/camera/image_raw")) == 6


def test_ros1_bag(tmp_path):
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    Image, Header, Time = (ts.types[n] for n in ("sensor_msgs/msg/Image", "std_msgs/msg/Header", "builtin_interfaces/msg/Time"))
    frames = _frames(4)
    path = tmp_path / "cam.bag"
    with Writer(path) as w:
        conn = w.add_connection("/usb_cam/image_raw", "sensor_msgs/msg/Image", typestore=ts)
        for i, (t, img) in enumerate(frames):
            sec, ns = int(t), int(round((t - int(t)) * 1e9))
            msg = Image(header=Header(seq=i, stamp=Time(sec=sec, nanosec=ns), frame_id="cam"), height=60, width=80,
                        encoding="mono8", is_bigendian=0, step=80, data=img.reshape(-1))
            w.write(conn, int(t * 1e9), ts.serialize_ros1(msg, "sensor_msgs/msg/Image"))
    ds = open_dataset(path, topic="/usb_cam/image_raw")
    assert len(ds) == 4 and ds.camera_settings is None
    np.testing.assert_allclose(ds.timestamps, [t for t, _ in frames], atol=1e-6)
    for f, (_, img) in zip(ds, frames):
        np.testing.assert_array_equal(f.image, img)


def test_zero_header_stamps_fall_back_to_receive_time(tmp_path):
    frames = [(0.0, img) for _, img in _frames(3)]
    bag = write_image_bag(frames, tmp_path / "bag", camera=None)
    # rewrite with log times 5 s, 5.1 s, ...: write_image_bag logs at the stamp, so build it by hand
    from rosbags.rosbag2 import Writer

    from hetslam.ros.extra import typestore

    bag2 = tmp_path / "bag2"
    with Writer(bag2, version=8) as w:
        c = w.add_connection("/camera/image_raw", rm.IMAGE, typestore=typestore())
        for i, (_, img) in enumerate(frames):
            w.write(c, int((5 + 0.1 * i) * 1e9), rm.serialize(rm.image_message(0.0, img)))
    ds = open_dataset(bag2, topic="/camera/image_raw")
    assert ds.timestamp_source == "receive time"
    np.testing.assert_allclose(ds.timestamps, [5.0, 5.1, 5.2])
    assert open_dataset(bag, topic="/camera/image_raw").timestamp_source == "receive time"


def test_camera_info_fills_what_the_settings_file_lacks(tmp_path):
    bag = write_image_bag(_frames(2), tmp_path / "bag", camera=CAM)
    settings = tmp_path / "orb_only.yaml"
    settings.write_text(NO_CAMERA_SETTINGS)
    cfg = load_dataset_settings(settings, open_dataset(bag, topic="/camera/image_raw"))
    assert (cfg.camera.fx, cfg.camera.fy, cfg.camera.cx, cfg.camera.cy) == (500.0, 501.0, 40.0, 30.5)
    assert cfg.camera.dist == (0.01, 0.0, 0.0, 0.0, 0.0) and (cfg.camera.width, cfg.camera.height) == (80, 60)
    assert cfg.orb.n_features == 1000 and cfg.camera.fps == 10.0
    # a settings file with the camera wins over the bag's CameraInfo
    kitti = load_dataset_settings(find_settings("KITTI04-12"), open_dataset(bag, topic="/camera/image_raw"))
    assert kitti.camera.fx == load_settings(find_settings("KITTI04-12")).camera.fx


def test_one_line_errors_name_the_topic_and_field(tmp_path):
    bag = write_image_bag(_frames(2), tmp_path / "nocam", camera=None)
    settings = tmp_path / "orb_only.yaml"
    settings.write_text(NO_CAMERA_SETTINGS)
    with pytest.raises(SettingsError) as e:
        load_dataset_settings(settings, open_dataset(bag, topic="/camera/image_raw"))
    msg = str(e.value)
    assert "\n" not in msg and "topic /camera/image_raw: no sensor_msgs/msg/CameraInfo" in msg
    assert f"{settings}: Camera.fx: missing" in msg
    with pytest.raises(DatasetError, match=r"topic /camera/nope: not in the bag \(image topics: /camera/image_raw"):
        open_dataset(bag, topic="/camera/nope")
    with pytest.raises(DatasetError, match=r"a ROS bag: pass --topic IMAGE_TOPIC"):
        open_dataset(bag)
    with pytest.raises(DatasetError, match=r"--topic /x applies to ROS bags"):
        open_dataset(tmp_path, topic="/x")

    from rosbags.rosbag2 import Writer

    from hetslam.ros.extra import typestore

    odd = tmp_path / "yuv"
    with Writer(odd, version=8) as w:
        c = w.add_connection("/camera/image_raw", rm.IMAGE, typestore=typestore())
        msg = rm.image_message(1.0, _frames(1)[0][1])
        msg.encoding = "yuv422"
        w.write(c, 1, rm.serialize(msg))
    with pytest.raises(DatasetError) as e:
        open_dataset(odd, topic="/camera/image_raw")
    assert str(e.value) == (f"{odd}: topic /camera/image_raw: encoding: 'yuv422' is not supported "
                            "(supported: mono8, 8UC1, rgb8, bgr8, rgba8, bgra8)")
