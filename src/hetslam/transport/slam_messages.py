"""SLAM data <-> wire messages: frames, per-frame poses, tracker status, and the tracker/mapper
messages of hetslam.map.messages (NewKeyFrame, InitialMap, ResetMap, MapUpdate).

Inside the map poses are T_cw (the core's convention) and travel as such; a Pose message and the
store hold T_wc (trajectory convention). The conversion is here, once.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hetslam.io.image_limits import (DEFAULT_LIMITS, PNG_SIGNATURE, ImageHeaderError, ImageLimits, ImageTooLargeError,
                                     check_byte_size, check_encoded_image, check_pixels)
from hetslam.map.messages import InitialMap, KeyFrameState, MapUpdate, NewKeyFrame, PointState, ResetMap
from hetslam.store.records import KeyframeRecord, PoseRecord, RunStatus
from hetslam.transport.arrays import array_from_proto, array_to_proto, transform_from_proto, transform_to_proto
from hetslam.transport.errors import FrameTooLargeError, MalformedMessageError
from hetslam.transport.proto_gen import frames_pb2, slam_pb2

# -- frames --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class WireFrame:
    run: str
    index: int
    timestamp: float
    image: np.ndarray  # HxW uint8 gray or HxWx3 uint8 (BGR)
    last: bool = False


def frame_to_proto(run: str, index: int, timestamp: float, image: np.ndarray, encoding: str = "png", last: bool = False) -> frames_pb2.Frame:
    """encoding "png" (lossless, ~2-3x smaller for camera images) or "raw"."""
    img = np.asarray(image)
    if img.dtype != np.uint8 or img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] != 3):
        raise MalformedMessageError(f"frame {index}: image must be HxW or HxWx3 uint8, got {img.shape} {img.dtype}")
    h, w = img.shape[:2]
    msg = frames_pb2.Frame(run=run, index=int(index), timestamp=float(timestamp), last=last)
    msg.image.width, msg.image.height = w, h
    if encoding == "png":
        import cv2

        ok, buf = cv2.imencode(".png", img)
        if not ok:
            raise MalformedMessageError(f"frame {index}: PNG encoding failed")
        msg.image.encoding, msg.image.data = frames_pb2.Image.PNG, buf.tobytes()
    elif encoding == "raw":
        msg.image.encoding = frames_pb2.Image.MONO8 if img.ndim == 2 else frames_pb2.Image.BGR8
        msg.image.data = np.ascontiguousarray(img).tobytes()
    else:
        raise MalformedMessageError(f"frame image encoding {encoding!r} is not 'png' or 'raw'")
    return msg


def frame_from_proto(msg: frames_pb2.Frame, limits: ImageLimits = DEFAULT_LIMITS) -> WireFrame:
    """A Frame message -> WireFrame. The image's size is checked against `limits` before it is
    decoded or copied: a PNG by its IHDR header (a small PNG can decode to gigabytes), a raw image by
    the width and height it claims (FrameTooLargeError, code TOO_LARGE)."""
    im = msg.image
    name = f"frame {msg.index} of run {msg.run!r}"
    try:
        if im.encoding == frames_pb2.Image.PNG:
            if not im.data.startswith(PNG_SIGNATURE):
                raise MalformedMessageError(f"{name}: PNG data does not decode (no PNG signature)")
            check_encoded_image(im.data, limits, name, require_header=True)
        elif im.width and im.height:
            check_pixels(im.width, im.height, limits, name)
            check_byte_size(len(im.data), limits, name)
    except ImageTooLargeError as exc:
        raise FrameTooLargeError(str(exc)) from None
    except ImageHeaderError as exc:
        raise MalformedMessageError(str(exc)) from None
    if im.encoding == frames_pb2.Image.PNG:
        import cv2

        img = cv2.imdecode(np.frombuffer(im.data, np.uint8), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise MalformedMessageError(f"{name}: PNG data does not decode")
        if img.dtype != np.uint8 or (img.ndim == 3 and img.shape[2] != 3):
            raise MalformedMessageError(f"{name}: PNG is {img.shape} {img.dtype}, expected 8-bit gray or BGR")
        if (im.width, im.height) not in ((0, 0), (img.shape[1], img.shape[0])):
            raise MalformedMessageError(f"{name}: PNG is {img.shape[1]}x{img.shape[0]} but the message says {im.width}x{im.height}")
    elif im.encoding in (frames_pb2.Image.MONO8, frames_pb2.Image.BGR8, frames_pb2.Image.RGB8):
        ch = 1 if im.encoding == frames_pb2.Image.MONO8 else 3
        if im.width == 0 or im.height == 0 or len(im.data) != im.width * im.height * ch:
            raise MalformedMessageError(f"{name}: {len(im.data)} bytes for a {im.width}x{im.height}x{ch} raw image")
        img = np.frombuffer(im.data, np.uint8).reshape((im.height, im.width) if ch == 1 else (im.height, im.width, 3)).copy()
        if im.encoding == frames_pb2.Image.RGB8:
            img = img[:, :, ::-1].copy()
    else:
        raise MalformedMessageError(f"{name}: image encoding unspecified")
    return WireFrame(msg.run, int(msg.index), float(msg.timestamp), img, bool(msg.last))


# -- poses and status ----------------------------------------------------------------------------


def invert_rigid(T: np.ndarray) -> np.ndarray:
    R, t = T[:3, :3], T[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ t
    return out


def _state_name(state) -> str:
    return getattr(state, "value", state)


def pose_record_from_track_result(result) -> PoseRecord:
    """A hetslam.tracking TrackResult (index, timestamp, state, reason, T_cw, new_keyframe) -> the
    record a Pose message carries."""
    T_cw = getattr(result, "T_cw", None)
    T_cr = getattr(result, "T_cr", None)
    ref_kf = int(getattr(result, "ref_kf", -1))
    return PoseRecord(
        frame_index=int(result.index), timestamp=float(result.timestamp),
        T_wc=None if T_cw is None else invert_rigid(np.asarray(T_cw, dtype=np.float64)),
        state=_state_name(result.state), reason=result.reason or "", keyframe_id=int(getattr(result, "new_keyframe", -1)),
        ref_kf=ref_kf if T_cr is not None and ref_kf >= 0 else -1,
        T_cr=None if T_cr is None or ref_kf < 0 else np.asarray(T_cr, dtype=np.float64),
    )  # fmt: skip


def pose_to_proto(run: str, rec: PoseRecord) -> slam_pb2.Pose:
    msg = slam_pb2.Pose(
        run=run, frame_index=rec.frame_index, timestamp=rec.timestamp, state=slam_pb2.TrackingState.Value(rec.state),
        reason=rec.reason, is_keyframe=rec.keyframe_id >= 0, keyframe_id=rec.keyframe_id,
    )  # fmt: skip
    if rec.T_wc is not None:
        transform_to_proto(rec.T_wc, out=msg.T_wc)
    msg.ref_kf = rec.ref_kf if rec.T_cr is not None else -1
    if rec.T_cr is not None:
        transform_to_proto(rec.T_cr, out=msg.T_cr)
    return msg


def _state_from_proto(value: int, what: str) -> str:
    if value == slam_pb2.TRACKING_STATE_UNSPECIFIED or value not in slam_pb2.TrackingState.values():
        raise MalformedMessageError(f"{what}: tracking state {value} unspecified or unknown")
    return slam_pb2.TrackingState.Name(value)


def pose_from_proto(msg: slam_pb2.Pose) -> tuple[str, PoseRecord]:
    what = f"pose of frame {msg.frame_index} of run {msg.run!r}"
    T = transform_from_proto(msg.T_wc, f"{what} T_wc") if msg.HasField("T_wc") else None
    T_cr = transform_from_proto(msg.T_cr, f"{what} T_cr") if msg.HasField("T_cr") else None
    if T_cr is not None and msg.ref_kf < 0:
        raise MalformedMessageError(f"{what}: T_cr without a reference keyframe (ref_kf {msg.ref_kf})")
    return msg.run, PoseRecord(int(msg.frame_index), float(msg.timestamp), T, _state_from_proto(msg.state, what), msg.reason,
                               int(msg.keyframe_id) if msg.is_keyframe else -1,
                               int(msg.ref_kf) if T_cr is not None else -1, T_cr)  # fmt: skip


def status_to_proto(st: RunStatus) -> slam_pb2.TrackerStatus:
    return slam_pb2.TrackerStatus(
        run=st.run, state=slam_pb2.TrackingState.Value(st.state), reason=st.reason, frames_seen=st.frames_seen,
        frames_lost=st.frames_lost, keyframes=st.keyframes, map_points=st.map_points,
        last_frame_index=st.last_frame_index, timestamp=st.timestamp, frames_dropped=st.frames_dropped,
        keyframes_pending=st.keyframes_pending,
    )  # fmt: skip


def status_from_proto(msg: slam_pb2.TrackerStatus) -> RunStatus:
    return RunStatus(
        run=msg.run, state=_state_from_proto(msg.state, f"status of run {msg.run!r}"), reason=msg.reason,
        frames_seen=msg.frames_seen, frames_lost=msg.frames_lost, keyframes=msg.keyframes, map_points=msg.map_points,
        last_frame_index=msg.last_frame_index, timestamp=msg.timestamp, frames_dropped=msg.frames_dropped,
        keyframes_pending=msg.keyframes_pending,
    )  # fmt: skip


# -- map messages (hetslam.map.messages) ---------------------------------------------------------


def keyframe_to_proto(kf: KeyFrameState, out: slam_pb2.KeyframeState | None = None) -> slam_pb2.KeyframeState:
    msg = slam_pb2.KeyframeState() if out is None else out
    msg.id, msg.frame_index, msg.timestamp, msg.parent = int(kf.id), int(kf.frame_index), float(kf.timestamp), int(kf.parent)
    transform_to_proto(kf.T_cw, out=msg.T_cw)
    array_to_proto(np.asarray(kf.uv, dtype=np.float64), msg.uv)
    array_to_proto(np.asarray(kf.uvu, dtype=np.float64), msg.uvu)
    array_to_proto(np.asarray(kf.octave, dtype=np.int32), msg.octave)
    array_to_proto(np.asarray(kf.angle, dtype=np.float64), msg.angle)
    array_to_proto(np.asarray(kf.desc, dtype=np.uint8), msg.desc)
    array_to_proto(np.asarray(kf.point_ids, dtype=np.int64), msg.point_ids)
    return msg


def keyframe_from_proto(msg: slam_pb2.KeyframeState) -> KeyFrameState:
    w = f"keyframe {msg.id}"
    uv = array_from_proto(msg.uv, f"{w} uv", dtype=np.float64, shape=(None, 2))
    n = len(uv)
    return KeyFrameState(
        id=int(msg.id), frame_index=int(msg.frame_index), timestamp=float(msg.timestamp),
        T_cw=transform_from_proto(msg.T_cw, f"{w} T_cw"), uv=uv,
        uvu=array_from_proto(msg.uvu, f"{w} uvu", dtype=np.float64, shape=(n, 2)),
        octave=array_from_proto(msg.octave, f"{w} octave", dtype=np.int32, shape=(n,)),
        angle=array_from_proto(msg.angle, f"{w} angle", dtype=np.float64, shape=(n,)),
        desc=array_from_proto(msg.desc, f"{w} desc", dtype=np.uint8, shape=(n, 32)),
        point_ids=array_from_proto(msg.point_ids, f"{w} point_ids", dtype=np.int64, shape=(n,)),
        parent=int(msg.parent),
    )  # fmt: skip


def point_to_proto(p: PointState, out: slam_pb2.MapPointState | None = None) -> slam_pb2.MapPointState:
    msg = slam_pb2.MapPointState() if out is None else out
    msg.id, msg.min_dist, msg.max_dist = int(p.id), float(p.min_dist), float(p.max_dist)
    msg.first_kf, msg.ref_kf = int(p.first_kf), int(p.ref_kf)
    msg.pos[:] = np.asarray(p.pos, dtype=np.float64).reshape(3).tolist()
    msg.normal[:] = np.asarray(p.normal, dtype=np.float64).reshape(3).tolist()
    msg.desc = np.asarray(p.desc, dtype=np.uint8).reshape(32).tobytes()
    return msg


def point_from_proto(msg: slam_pb2.MapPointState) -> PointState:
    w = f"map point {msg.id}"
    if len(msg.pos) != 3 or len(msg.normal) != 3 or len(msg.desc) != 32:
        raise MalformedMessageError(f"{w}: pos/normal need 3 values and desc 32 bytes, got {len(msg.pos)}/{len(msg.normal)}/{len(msg.desc)}")
    pos = np.array(msg.pos, dtype=np.float64)
    if not np.isfinite(pos).all():
        raise MalformedMessageError(f"{w}: position has NaN or Inf")
    return PointState(id=int(msg.id), pos=pos, desc=np.frombuffer(msg.desc, np.uint8).copy(),
                      normal=np.array(msg.normal, dtype=np.float64), min_dist=msg.min_dist, max_dist=msg.max_dist,
                      first_kf=int(msg.first_kf), ref_kf=int(msg.ref_kf))  # fmt: skip


def map_message_to_proto(m):
    """NewKeyFrame | InitialMap | ResetMap | MapUpdate -> its wire message."""
    if isinstance(m, NewKeyFrame):
        msg = slam_pb2.NewKeyframe(run=m.run)
        keyframe_to_proto(m.keyframe, msg.keyframe)
        msg.visible_delta.update({int(k): int(v) for k, v in m.visible_delta.items()})
        msg.found_delta.update({int(k): int(v) for k, v in m.found_delta.items()})
        return msg
    if isinstance(m, InitialMap):
        msg = slam_pb2.InitialMap(run=m.run)
        for kf in m.keyframes:
            keyframe_to_proto(kf, msg.keyframes.add())
        for p in m.points:
            point_to_proto(p, msg.points.add())
        return msg
    if isinstance(m, ResetMap):
        return slam_pb2.ResetMap(run=m.run)
    if isinstance(m, MapUpdate):
        msg = slam_pb2.MapUpdate(run=m.run, seq=int(m.seq), processed_keyframe=int(m.processed_keyframe),
                                 removed_points=[int(i) for i in m.removed_points],
                                 removed_keyframes=[int(i) for i in m.removed_keyframes])  # fmt: skip
        for kf in m.keyframes:
            keyframe_to_proto(kf, msg.keyframes.add())
        for p in m.points:
            point_to_proto(p, msg.points.add())
        msg.replaced_points.update({int(k): int(v) for k, v in m.replaced_points.items()})
        return msg
    raise MalformedMessageError(f"{type(m).__name__} is not a map message")


def map_message_from_proto(msg):
    if isinstance(msg, slam_pb2.NewKeyframe):
        return NewKeyFrame(run=msg.run, keyframe=keyframe_from_proto(msg.keyframe),
                           visible_delta=dict(msg.visible_delta), found_delta=dict(msg.found_delta))  # fmt: skip
    if isinstance(msg, slam_pb2.InitialMap):
        return InitialMap(run=msg.run, keyframes=[keyframe_from_proto(k) for k in msg.keyframes],
                          points=[point_from_proto(p) for p in msg.points])  # fmt: skip
    if isinstance(msg, slam_pb2.ResetMap):
        return ResetMap(run=msg.run)
    if isinstance(msg, slam_pb2.MapUpdate):
        return MapUpdate(run=msg.run, seq=int(msg.seq), keyframes=[keyframe_from_proto(k) for k in msg.keyframes],
                         points=[point_from_proto(p) for p in msg.points], removed_points=list(msg.removed_points),
                         removed_keyframes=list(msg.removed_keyframes), replaced_points=dict(msg.replaced_points),
                         processed_keyframe=int(msg.processed_keyframe))  # fmt: skip
    raise MalformedMessageError(f"{type(msg).__name__} is not a map message")


KEYFRAME_STREAM_TYPES = (slam_pb2.NewKeyframe, slam_pb2.InitialMap, slam_pb2.ResetMap)


def keyframe_records(keyframes: list[KeyFrameState]) -> list[KeyframeRecord]:
    """Map keyframes (T_cw) -> store records (T_wc)."""
    return [KeyframeRecord(int(k.id), int(k.frame_index), float(k.timestamp), invert_rigid(np.asarray(k.T_cw, dtype=np.float64)))
            for k in keyframes]  # fmt: skip
