"""ROS 2 messages (hetslam.ros.messages): images in, poses / tf / point clouds out, checked by
decoding with rosbags' typestore (an independent CDR implementation); the ros extra's error line."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

pytest.importorskip("rosbags", reason="rosbags (the 'ros' extra) is not installed")

from hetslam.errors import DatasetError, FrameError  # noqa: E402
from hetslam.ros import extra  # noqa: E402
from hetslam.ros import messages as rm  # noqa: E402
from hetslam.ros.names import bridge_key, ros_token, run_topic  # noqa: E402

TOPIC = "/cam/image_raw"


def _gray(h=37, w=53, seed=0):
    return np.random.default_rng(seed).integers(0, 256, (h, w), dtype=np.uint8)


def _pose(seed=0):
    rng = np.random.default_rng(seed)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
    T[:3, 3] = rng.normal(size=3) * 5
    return T


def _roundtrip(msg):
    return rm.deserialize(rm.serialize(msg), msg.__msgtype__)


@pytest.mark.parametrize("encoding", ["mono8", "rgb8", "bgr8"])
def test_image_encodings_read_back_as_the_same_gray(encoding):
    g = _gray()
    msg = _roundtrip(rm.image_message(1.5, g, encoding))
    assert msg.encoding == encoding and (msg.height, msg.width) == g.shape
    np.testing.assert_array_equal(rm.image_to_gray(msg, rm.IMAGE, TOPIC), g)


def test_colour_channels_are_read_in_their_encodings_order():
    rgb = np.zeros((4, 6, 3), np.uint8)
    rgb[..., 0] = 255  # pure red in rgb8
    msg = rm.image_message(0.0, np.zeros((4, 6), np.uint8), "rgb8")
    msg.data = rgb.reshape(-1)
    red = rm.image_to_gray(msg, rm.IMAGE, TOPIC)
    msg.encoding = "bgr8"  # the same bytes read as blue
    blue = rm.image_to_gray(msg, rm.IMAGE, TOPIC)
    assert red[0, 0] == 76 and blue[0, 0] == 29  # 0.299 * 255, 0.114 * 255


def test_row_padding_by_step_is_skipped():
    g = _gray(5, 7)
    padded = np.zeros((5, 12), np.uint8)
    padded[:, :7] = g
    msg = rm.image_message(0.0, g, "mono8")
    msg.step, msg.data = 12, padded.reshape(-1)
    np.testing.assert_array_equal(rm.image_to_gray(msg, rm.IMAGE, TOPIC), g)


def test_compressed_png_is_lossless_and_jpeg_close():
    g = _gray(48, 64)
    png = _roundtrip(rm.compressed_image_message(0.0, g, "png"))
    np.testing.assert_array_equal(rm.image_to_gray(png, rm.COMPRESSED_IMAGE, TOPIC), g)
    smooth = np.tile(np.arange(64, dtype=np.uint8) * 3, (48, 1))
    jpg = _roundtrip(rm.compressed_image_message(0.0, smooth, "jpeg", quality=95))
    assert np.abs(rm.image_to_gray(jpg, rm.COMPRESSED_IMAGE, TOPIC).astype(int) - smooth).max() <= 4


def test_bad_images_name_the_topic_and_the_field():
    msg = rm.image_message(0.0, _gray(), "mono8")
    msg.encoding = "yuv422"
    with pytest.raises(DatasetError, match=r"^/cam/image_raw: encoding: 'yuv422' is not supported") as e:
        rm.image_to_gray(msg, rm.IMAGE, TOPIC)
    assert "\n" not in str(e.value)
    msg.encoding, msg.step = "mono8", 10
    with pytest.raises(FrameError, match=r"/cam/image_raw: step: 10 bytes per row"):
        rm.image_to_gray(msg, rm.IMAGE, TOPIC)
    msg.step, msg.data = 53, msg.data[:100]
    with pytest.raises(FrameError, match=r"/cam/image_raw: data: 100 bytes"):
        rm.image_to_gray(msg, rm.IMAGE, TOPIC)
    comp = rm.compressed_image_message(0.0, _gray(), "png")
    comp.format = "theora"
    with pytest.raises(DatasetError, match=r"/cam/image_raw: format: 'theora'"):
        rm.image_to_gray(comp, rm.COMPRESSED_IMAGE, TOPIC)
    comp.format, comp.data = "png", np.arange(20, dtype=np.uint8)
    with pytest.raises(FrameError, match=r"/cam/image_raw: data: cannot decode"):
        rm.image_to_gray(comp, rm.COMPRESSED_IMAGE, TOPIC)


def test_camera_info_gives_the_settings_fields():
    info = _roundtrip(rm.camera_info_message(0.0, 700.5, 701.0, 600.25, 180.5, 1226, 370, (0.1, -0.2, 0.001, 0.002, 0.03)))
    got = rm.camera_settings_from_info(info, "/cam/camera_info")
    assert got == {"Camera.fx": 700.5, "Camera.fy": 701.0, "Camera.cx": 600.25, "Camera.cy": 180.5,
                   "Camera.k1": 0.1, "Camera.k2": -0.2, "Camera.p1": 0.001, "Camera.p2": 0.002, "Camera.k3": 0.03,
                   "Camera.width": 1226, "Camera.height": 370}
    info.k = np.zeros(9)
    with pytest.raises(DatasetError, match=r"^/cam/camera_info: k: not a camera matrix"):
        rm.camera_settings_from_info(info, "/cam/camera_info")
    info = rm.camera_info_message(0.0, 1, 1, 0, 0, 10, 10, (0.1, 0, 0, 0, 0))
    info.distortion_model = "equidistant"
    with pytest.raises(DatasetError, match=r"/cam/camera_info: distortion_model: 'equidistant'"):
        rm.camera_settings_from_info(info, "/cam/camera_info")


def test_pose_path_and_tf_hold_T_wc_through_cdr():
    T = _pose(3)
    ps = _roundtrip(rm.pose_stamped(12.25, T))
    assert ps.header.frame_id == "map" and rm.stamp_seconds(ps.header.stamp) == 12.25
    np.testing.assert_allclose(rm.pose_to_matrix(ps.pose), T, atol=1e-12)
    # the position is the camera centre in the map: T_wc's translation, -R_cw^T t_cw of the core's T_cw
    T_cw = np.linalg.inv(T)
    np.testing.assert_allclose([ps.pose.position.x, ps.pose.position.y, ps.pose.position.z],
                               -T_cw[:3, :3].T @ T_cw[:3, 3], atol=1e-12)
    tf = _roundtrip(rm.tf_message(12.25, T)).transforms
    assert len(tf) == 1 and (tf[0].header.frame_id, tf[0].child_frame_id) == ("map", "camera")
    np.testing.assert_allclose(rm.transform_to_matrix(tf[0].transform), T, atol=1e-12)
    poses = [_pose(i) for i in range(5)]
    path = _roundtrip(rm.path_msg([0.1 * i for i in range(5)], poses))
    assert rm.stamp_seconds(path.header.stamp) == pytest.approx(0.4)
    np.testing.assert_allclose([rm.pose_to_matrix(p.pose) for p in path.poses], poses, atol=1e-12)


def test_point_cloud_holds_the_map_points():
    xyz = np.random.default_rng(1).normal(size=(200, 3)) * 10
    pc = _roundtrip(rm.point_cloud2(3.0, xyz))
    assert (pc.height, pc.width, pc.point_step, pc.row_step) == (1, 200, 12, 2400)
    assert [(f.name, f.offset, f.datatype) for f in pc.fields] == [("x", 0, 7), ("y", 4, 7), ("z", 8, 7)]
    np.testing.assert_allclose(rm.cloud_xyz(pc), xyz.astype(np.float32), rtol=0, atol=0)
    assert rm.cloud_xyz(_roundtrip(rm.point_cloud2(3.0, np.zeros((0, 3))))).shape == (0, 3)


def test_stamps_round_to_the_nanosecond():
    t = rm.ros_time(1234.000000001)
    assert (t.sec, t.nanosec) == (1234, 1)
    assert rm.stamp_seconds(rm.ros_time(0.3)) == pytest.approx(0.3, abs=1e-9)


def test_names():
    assert ros_token("kitti07-000-159") == "kitti07_000_159"
    assert ros_token("07") == "run_07" and ros_token("a..b") == "a_b"
    assert run_topic("my-run", "pose") == "/hetslam/my_run/pose"
    assert bridge_key("/hetslam/my_run/tf") == "hetslam/my_run/tf"


def test_missing_extra_names_the_install(monkeypatch):
    monkeypatch.setattr(extra.importlib.util, "find_spec", lambda name: None)
    with pytest.raises(extra.RosExtraMissing, match=r"needs the ros extra \(rosbags not installed\): "
                                                    r"pip install 'hetslam\[ros\]'"):
        extra.require_ros_extra("--rosbag2")
