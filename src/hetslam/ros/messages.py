"""ROS 2 messages of a run, built with rosbags' typestore, and the images a camera publishes, read.

Conventions (REP 103 / 105, docs/ros.md): a PoseStamped, a Path entry and the map -> camera
transform all hold T_wc, the camera in the map frame (position = camera centre, orientation = the
camera's axes in the map); hetslam's core keeps T_cw, trajectory files T_wc, so these equal
trajectory.tum. Stamps are the frames' timestamps."""

from __future__ import annotations

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from hetslam.errors import DatasetError, FrameError
from hetslam.ros.extra import typestore
from hetslam.ros.names import CAMERA_FRAME, MAP_FRAME

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
PATH = "nav_msgs/msg/Path"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
POINT_CLOUD2 = "sensor_msgs/msg/PointCloud2"
IMAGE_TYPES = (IMAGE, COMPRESSED_IMAGE)
# sensor_msgs/Image encodings read as gray: channels and the cv2 conversion (None: already gray)
ENCODINGS = {"mono8": (1, None), "8UC1": (1, None), "rgb8": (3, cv2.COLOR_RGB2GRAY), "bgr8": (3, cv2.COLOR_BGR2GRAY),
             "rgba8": (4, cv2.COLOR_RGBA2GRAY), "bgra8": (4, cv2.COLOR_BGRA2GRAY)}
# CompressedImage.format names cv2.imdecode reads ("jpeg", "png", "bgr8; jpeg compressed bgr8", ...)
COMPRESSED_FORMATS = ("jpeg", "jpg", "png")


def _t(name: str):
    return typestore().types[name]


# ---- writing ---------------------------------------------------------------------------------


def ros_time(seconds: float):
    """builtin_interfaces/Time of a timestamp in seconds (rounded to the nanosecond)."""
    ns = int(round(float(seconds) * 1e9))
    return _t("builtin_interfaces/msg/Time")(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def stamp_seconds(stamp) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def header(seconds: float, frame_id: str):
    return _t("std_msgs/msg/Header")(stamp=ros_time(seconds), frame_id=frame_id)


def _position_orientation(T_wc: np.ndarray):
    T = np.asarray(T_wc, np.float64)
    qx, qy, qz, qw = Rotation.from_matrix(T[:3, :3]).as_quat()
    return T[:3, 3], (qx, qy, qz, qw)


def pose_msg(T_wc: np.ndarray):
    (x, y, z), (qx, qy, qz, qw) = _position_orientation(T_wc)
    return _t("geometry_msgs/msg/Pose")(position=_t("geometry_msgs/msg/Point")(x=x, y=y, z=z),
                                        orientation=_t("geometry_msgs/msg/Quaternion")(x=qx, y=qy, z=qz, w=qw))


def pose_stamped(seconds: float, T_wc: np.ndarray, frame_id: str = MAP_FRAME):
    return _t(POSE_STAMPED)(header=header(seconds, frame_id), pose=pose_msg(T_wc))


def path_msg(stamps, poses, frame_id: str = MAP_FRAME, seconds: float | None = None):
    """nav_msgs/Path of T_wc poses; its own stamp is the last pose's unless given."""
    stamps = list(stamps)
    entries = [pose_stamped(s, T, frame_id) for s, T in zip(stamps, poses)]
    return _t(PATH)(header=header(seconds if seconds is not None else (stamps[-1] if stamps else 0.0), frame_id),
                    poses=entries)


def tf_message(seconds: float, T_wc: np.ndarray, parent: str = MAP_FRAME, child: str = CAMERA_FRAME):
    """tf2_msgs/TFMessage with the one transform parent -> child: the child (camera) in the parent
    (map) frame, which is T_wc (tf's transform takes child coordinates to parent coordinates)."""
    (x, y, z), (qx, qy, qz, qw) = _position_orientation(T_wc)
    transform = _t("geometry_msgs/msg/Transform")(
        translation=_t("geometry_msgs/msg/Vector3")(x=x, y=y, z=z),
        rotation=_t("geometry_msgs/msg/Quaternion")(x=qx, y=qy, z=qz, w=qw))
    ts = _t("geometry_msgs/msg/TransformStamped")(header=header(seconds, parent), child_frame_id=child, transform=transform)
    return _t(TF_MESSAGE)(transforms=[ts])


def point_cloud2(seconds: float, xyz: np.ndarray, frame_id: str = MAP_FRAME):
    """sensor_msgs/PointCloud2 of map points: one row, fields x y z float32, little-endian, dense."""
    pts = np.ascontiguousarray(np.asarray(xyz, np.float64).reshape(-1, 3), dtype="<f4")
    field = _t("sensor_msgs/msg/PointField")
    fields = [field(name=n, offset=4 * i, datatype=field.FLOAT32, count=1) for i, n in enumerate("xyz")]
    return _t(POINT_CLOUD2)(header=header(seconds, frame_id), height=1, width=len(pts), fields=fields,
                            is_bigendian=False, point_step=12, row_step=12 * len(pts),
                            data=np.frombuffer(pts.tobytes(), np.uint8), is_dense=True)


def serialize(msg) -> bytes:
    """Plain CDR (little-endian, with its 4-byte encapsulation header), as ROS 2 and the bridge carry it."""
    return bytes(typestore().serialize_cdr(msg, msg.__msgtype__))


def deserialize(data: bytes, msgtype: str):
    return typestore().deserialize_cdr(data, msgtype)


# ---- reading ---------------------------------------------------------------------------------


def _matrix(q, t) -> np.ndarray:
    """A ROS quaternion (x y z w fields) and a vector (x y z fields) -> (4,4)."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
    T[:3, 3] = [t.x, t.y, t.z]
    return T


def pose_to_matrix(pose) -> np.ndarray:
    """geometry_msgs/Pose -> T_wc (4,4)."""
    return _matrix(pose.orientation, pose.position)


def transform_to_matrix(tr) -> np.ndarray:
    """geometry_msgs/Transform -> (4,4)."""
    return _matrix(tr.rotation, tr.translation)


def cloud_xyz(msg) -> np.ndarray:
    """The x y z float32 fields of a PointCloud2 (any point_step) -> (N,3) float64."""
    offsets = {f.name: f.offset for f in msg.fields}
    if any(k not in offsets for k in "xyz"):
        raise DatasetError(f"PointCloud2: fields: needs x, y and z, has {', '.join(offsets) or 'none'}")
    n = msg.width * msg.height
    dtype = np.dtype({"names": list("xyz"), "formats": [">f4" if msg.is_bigendian else "<f4"] * 3,
                      "offsets": [offsets[k] for k in "xyz"], "itemsize": msg.point_step})
    rec = np.frombuffer(np.asarray(msg.data, np.uint8).tobytes(), dtype, count=n)
    return np.stack([rec[k] for k in "xyz"], axis=1).astype(np.float64)


def check_image_message(msg, msgtype: str, topic: str) -> None:
    """DatasetError (one line, naming the topic and the field) for an image this reader cannot take:
    checked on a topic's first message, so a whole run is not skipped frame by frame."""
    if msgtype == IMAGE:
        if msg.encoding not in ENCODINGS:
            raise DatasetError(f"{topic}: encoding: '{msg.encoding}' is not supported "
                               f"(supported: {', '.join(ENCODINGS)})")
    elif msgtype == COMPRESSED_IMAGE:
        if not any(f in msg.format.lower() for f in COMPRESSED_FORMATS):
            raise DatasetError(f"{topic}: format: '{msg.format}' is not supported (supported: jpeg, png)")
    else:
        raise DatasetError(f"{topic}: type {msgtype} is not an image (supported: {', '.join(IMAGE_TYPES)})")


def image_to_gray(msg, msgtype: str, topic: str) -> np.ndarray:
    """sensor_msgs/Image (mono8, rgb8, bgr8, rgba8, bgra8; row padding by `step`) or CompressedImage
    (jpeg, png) -> (H, W) uint8 gray. FrameError names the topic and the field that is wrong."""
    check_image_message(msg, msgtype, topic)
    data = np.asarray(msg.data, np.uint8)
    if msgtype == COMPRESSED_IMAGE:
        image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
        if image is None:
            raise FrameError(f"{topic}: data: cannot decode the {msg.format} image ({data.size} bytes)")
        if image.ndim == 3:
            image = cv2.cvtColor(image, cv2.COLOR_BGRA2GRAY if image.shape[2] == 4 else cv2.COLOR_BGR2GRAY)
        if image.dtype != np.uint8:
            raise FrameError(f"{topic}: data: a {image.dtype} image; 8-bit images only")
        return np.ascontiguousarray(image)
    channels, code = ENCODINGS[msg.encoding]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    if h <= 0 or w <= 0:
        raise FrameError(f"{topic}: width/height: {w}x{h} is empty")
    if step < w * channels:
        raise FrameError(f"{topic}: step: {step} bytes per row, a {msg.encoding} row of {w} pixels needs {w * channels}")
    if data.size < h * step:
        raise FrameError(f"{topic}: data: {data.size} bytes, {h} rows of step {step} need {h * step}")
    rows = data[: h * step].reshape(h, step)[:, : w * channels]
    image = rows.reshape(h, w, channels) if channels > 1 else rows
    return np.ascontiguousarray(image if code is None else cv2.cvtColor(image, code))


def image_message(seconds: float, gray: np.ndarray, encoding: str = "mono8", frame_id: str = CAMERA_FRAME):
    """A sensor_msgs/Image of a gray image as mono8, rgb8 or bgr8 (the channels repeated): what a
    camera driver publishes; for tests and for replaying a dataset into ROS."""
    g = np.ascontiguousarray(gray, np.uint8)
    img = g if encoding == "mono8" else np.repeat(g[:, :, None], 3, axis=2)
    channels = 1 if img.ndim == 2 else img.shape[2]
    return _t(IMAGE)(header=header(seconds, frame_id), height=g.shape[0], width=g.shape[1], encoding=encoding,
                     is_bigendian=0, step=g.shape[1] * channels, data=img.reshape(-1))


def compressed_image_message(seconds: float, gray: np.ndarray, fmt: str = "png", quality: int = 95,
                             frame_id: str = CAMERA_FRAME):
    """A sensor_msgs/CompressedImage (png or jpeg) of a gray image, as image_transport's compressed."""
    params = [cv2.IMWRITE_JPEG_QUALITY, int(quality)] if fmt == "jpeg" else []
    ok, buf = cv2.imencode(".jpg" if fmt == "jpeg" else ".png", np.asarray(gray, np.uint8), params)
    if not ok:
        raise FrameError(f"cannot encode a {gray.shape} image as {fmt}")
    return _t(COMPRESSED_IMAGE)(header=header(seconds, frame_id), format=fmt, data=buf.reshape(-1))


def camera_info_message(seconds: float, fx: float, fy: float, cx: float, cy: float, width: int, height: int,
                        dist=(0.0, 0.0, 0.0, 0.0, 0.0), frame_id: str = CAMERA_FRAME):
    """sensor_msgs/CameraInfo of a pinhole camera with plumb_bob distortion (k1 k2 p1 p2 k3)."""
    K = np.array([fx, 0, cx, 0, fy, cy, 0, 0, 1], np.float64)
    P = np.array([fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0], np.float64)
    roi = _t("sensor_msgs/msg/RegionOfInterest")(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    return _t(CAMERA_INFO)(header=header(seconds, frame_id), height=int(height), width=int(width),
                           distortion_model="plumb_bob", d=np.asarray(dist, np.float64), k=K,
                           r=np.eye(3).reshape(-1), p=P, binning_x=0, binning_y=0, roi=roi)


# the settings keys (hetslam.io.settings) a CameraInfo gives
def camera_settings_from_info(msg, topic: str) -> dict[str, float]:
    """CameraInfo -> {"Camera.fx": ..., "Camera.k1": ..., "Camera.width": ...}: the intrinsics K and
    the distortion D (plumb_bob: k1 k2 p1 p2 k3; none: zeros). DatasetError names topic and field."""
    k = np.asarray(msg.k, np.float64).reshape(-1)
    if k.size != 9 or not (k[0] > 0 and k[4] > 0):
        raise DatasetError(f"{topic}: k: not a camera matrix (fx = k[0] and fy = k[4] must be > 0), got {k.tolist()}")
    d = np.asarray(msg.d, np.float64).reshape(-1)
    model = msg.distortion_model
    if d.size and np.any(d != 0) and model not in ("plumb_bob", "radtan"):
        raise DatasetError(f"{topic}: distortion_model: '{model}' is not supported (plumb_bob: k1 k2 p1 p2 k3)")
    if d.size > 5:
        raise DatasetError(f"{topic}: d: {d.size} coefficients, plumb_bob has 5 (k1 k2 p1 p2 k3)")
    d = np.concatenate([d, np.zeros(5 - d.size)])
    out = {"Camera.fx": k[0], "Camera.fy": k[4], "Camera.cx": k[2], "Camera.cy": k[5],
           "Camera.k1": d[0], "Camera.k2": d[1], "Camera.p1": d[2], "Camera.p2": d[3], "Camera.k3": d[4]}
    if msg.width > 0 and msg.height > 0:
        out |= {"Camera.width": int(msg.width), "Camera.height": int(msg.height)}
    return {key: (v if isinstance(v, int) else float(v)) for key, v in out.items()}
