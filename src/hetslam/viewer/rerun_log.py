"""What a run looks like in rerun: entity paths, colours and the log calls (runs on the viewer's thread).

Entities (world = the first keyframe's camera frame, x right, y down, z forward: rerun's RDF):
    world/camera                   the current camera's pose T_wc (Transform3D)
    world/camera/image             its pinhole frustum (static intrinsics) and image (JPEG)
    world/camera/image/keypoints   the frame's keypoints, coloured by KEYPOINT_COLORS
    world/trajectory               every posed frame's camera centre, as tracked (LineStrips3D)
    world/keyframes                the keyframes' centres on their latest poses (Points3D)
    world/map_points               map points, coloured by how many keyframes observe them
    world/graph/spanning_tree | covisibility | loops   keyframe graph edges (LineStrips3D)
    tracking/state, tracking/tracked_points, timings_ms/<block>   time series (Scalars)
    log/tracking, log/loops        state changes and closed loops (TextLog)
Timelines: `frame` (the frame index) and `time` (the frame's timestamp, seconds).
"""

from __future__ import annotations

import time

import numpy as np

from hetslam.viewer.model import MapModel

STATE_CODES = {"NOT_INITIALIZED": 0, "INITIALIZING": 1, "OK": 2, "LOST": 3, "DROPPED": 4}
# keypoint states: matched to a map point made before the newest keyframe / to one the newest
# keyframe made (new), rejected by the pose optimization (outlier), no map point
KEYPOINT_STATES = ("matched", "new", "outlier", "unmatched")
KEYPOINT_COLORS = np.array([[40, 220, 40], [40, 160, 255], [255, 50, 50], [170, 170, 170]], np.uint8)
JPEG_QUALITY = 80
# The map (points, keyframes, edges) is re-logged at most this often, on a loop, and at the end: each
# log rebuilds the drawn arrays (~10-20 ms on a KITTI map) and rerun spends ~7 ms of CPU per thousand
# edges logged: CPU the tracker and the mapper share on a small box, so not at every keyframe.
MAP_INTERVAL_S = 1.0


def keypoint_states(point_ids: np.ndarray, pose_outliers: np.ndarray, first_kf: dict[int, int],
                    newest_kf: int) -> np.ndarray:
    """(N,) index into KEYPOINT_STATES per keypoint."""
    st = np.full(len(point_ids), 3, np.int8)
    has = point_ids >= 0
    st[has] = 0
    if newest_kf >= 0 and has.any():
        idx = np.flatnonzero(has)
        new = np.fromiter((first_kf.get(int(p), -1) >= newest_kf for p in point_ids[idx]), bool, len(idx))
        st[idx[new]] = 1
    st[(~has) & pose_outliers] = 2
    return st


def observation_colors(counts: np.ndarray) -> np.ndarray:
    """(M,3) uint8: few observing keyframes dark blue-purple, many yellow (viridis-like ramp, saturating at 10)."""
    ramp = np.array([[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]], float)
    x = np.clip((np.asarray(counts, float) - 1.0) / 9.0, 0.0, 1.0) * (len(ramp) - 1)
    lo = np.floor(x).astype(int)
    hi = np.minimum(lo + 1, len(ramp) - 1)
    f = (x - lo)[:, None]
    return (ramp[lo] * (1 - f) + ramp[hi] * f).astype(np.uint8)


def set_frame_time(rec, index: int, timestamp: float) -> None:
    rec.set_time("frame", sequence=int(index))
    if timestamp > 1e8:  # unix seconds (TUM, ROS stamps)
        rec.set_time("time", timestamp=float(timestamp))
    else:  # seconds from the sequence's start (KITTI, the simulator)
        rec.set_time("time", duration=float(timestamp))


def encode_jpeg(image: np.ndarray) -> bytes | None:
    import cv2

    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    return buf.tobytes() if ok else None


def warm_up(rr) -> None:
    """Build one of each archetype logged, unlogged: the first conversion imports modules (pyarrow's
    pandas shim, ~0.5 s holding the interpreter lock); this runs it before the run, not in the middle."""
    rr.Transform3D(translation=np.zeros(3), mat3x3=np.eye(3))
    rr.Points3D(np.zeros((2, 3)), colors=np.zeros((2, 3), np.uint8), radii=[-2.0])
    rr.Points2D(np.zeros((2, 2), np.float32), colors=np.zeros((2, 3), np.uint8), radii=[-2.0])
    rr.LineStrips3D([np.zeros((2, 3))], colors=[[0, 0, 0]], radii=[-1.0])
    rr.Scalars([0.0])
    rr.EncodedImage(contents=b"\xff\xd8", media_type="image/jpeg")
    rr.TextLog("warm-up", level="INFO")


class RerunSink:
    """Turns frame views and map messages into rerun log calls on one RecordingStream."""

    def __init__(self, rec, rr) -> None:
        self.rec, self.rr = rec, rr
        self.model = MapModel()
        self.centres: list[np.ndarray] = []
        self._map_dirty = False
        self._map_logged_at = 0.0
        self._last_state: tuple[str, str] | None = None
        self._frame_time: tuple[int, float] | None = None
        self.frames_logged = 0
        self.map_logs = 0
        self.map_log_s = 0.0  # thread CPU spent re-logging the map

    def start(self, run: str, camera) -> None:
        rr, rec = self.rr, self.rec
        rec.log("world", rr.ViewCoordinates.RDF, static=True)
        if camera is not None:
            rec.log("world/camera/image", rr.Pinhole(focal_length=[camera.fx, camera.fy],
                                                     principal_point=[camera.cx, camera.cy],
                                                     width=camera.width, height=camera.height,
                                                     camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=0.3),
                    static=True)
        for i, name in enumerate(KEYPOINT_STATES):  # a legend for the keypoint colours
            rec.log(f"legend/keypoints/{name}", rr.TextLog(name, color=KEYPOINT_COLORS[i].tolist()), static=True)
        rec.log("log/tracking", rr.TextLog(f"run {run}"), static=True)

    # ---- frames --------------------------------------------------------------------------------
    def frame(self, v) -> None:
        rr, rec = self.rr, self.rec
        set_frame_time(rec, v.index, v.timestamp)
        self._frame_time = (v.index, v.timestamp)
        if v.T_cw is not None:
            T_wc = np.linalg.inv(v.T_cw)
            rec.log("world/camera", rr.Transform3D(translation=T_wc[:3, 3], mat3x3=T_wc[:3, :3]))
            self.centres.append(T_wc[:3, 3].copy())
            self._log_trajectory()
        if v.image is not None:
            jpg = encode_jpeg(v.image)
            if jpg is not None:
                rec.log("world/camera/image", rr.EncodedImage(contents=jpg, media_type="image/jpeg"))
        if v.uv is not None:
            st = keypoint_states(v.point_ids, v.pose_outliers, self.model.first_kf, self.model.newest_keyframe())
            rec.log("world/camera/image/keypoints", rr.Points2D(v.uv, colors=KEYPOINT_COLORS[st], radii=[-2.0]))
        rec.log("tracking/state", rr.Scalars([STATE_CODES.get(v.state, -1)]))
        rec.log("tracking/tracked_points", rr.Scalars([v.n_tracked]))
        for name, ms in v.timings_ms.items():
            rec.log(f"timings_ms/{name}", rr.Scalars([ms]))
        if (v.state, v.reason) != self._last_state:
            self._last_state = (v.state, v.reason)
            level = "WARN" if v.state == "LOST" else "INFO"
            rec.log("log/tracking", rr.TextLog(f"frame {v.index}: {v.state} {v.reason}".rstrip(), level=level))
        self.frames_logged += 1
        self.log_map()

    def pose(self, index: int, timestamp: float, state: str, reason: str, T_wc: np.ndarray | None,
             keyframe_id: int = -1) -> None:
        """A frame known by its pose record only (a stored run, the services' poses stream)."""
        rr, rec = self.rr, self.rec
        set_frame_time(rec, index, timestamp)
        self._frame_time = (index, timestamp)
        if T_wc is not None:
            rec.log("world/camera", rr.Transform3D(translation=T_wc[:3, 3], mat3x3=T_wc[:3, :3]))
            self.centres.append(np.asarray(T_wc[:3, 3], float).copy())
            self._log_trajectory()
        rec.log("tracking/state", rr.Scalars([STATE_CODES.get(state, -1)]))
        if (state, reason) != self._last_state:
            self._last_state = (state, reason)
            rec.log("log/tracking", rr.TextLog(f"frame {index}: {state} {reason}".rstrip(),
                                               level="WARN" if state == "LOST" else "INFO"))
        self.frames_logged += 1
        self.log_map()

    def _log_trajectory(self) -> None:
        # the whole strip each time: cheap up to a few thousand frames, then every 10th frame
        # (re-logging n points per frame would make the recording grow with n squared)
        n = len(self.centres)
        if n <= 2000 or n % 10 == 0:
            self.rec.log("world/trajectory", self.rr.LineStrips3D([np.array(self.centres)], colors=[[255, 140, 0]],
                                                                  radii=[-1.5]))

    # ---- the map -------------------------------------------------------------------------------
    def map_message(self, msg) -> None:
        if not self.model.apply(msg):
            return
        self._map_dirty = True
        if hasattr(msg, "loop_kf"):
            self.rec.log("log/loops", self.rr.TextLog(
                f"loop closed: keyframe {msg.kf} (frame {msg.frame_index}) onto keyframe {msg.loop_kf} "
                f"(frame {msg.loop_frame_index}), {msg.matches} matches, scale {msg.scale:.3f}"))
            self.log_map(force=True)

    def log_map(self, force: bool = False) -> None:
        """The points, keyframes and graph edges as the model has them now, at the latest frame's time;
        at most every MAP_INTERVAL_S unless forced (a new keyframe, a loop, the end)."""
        now = time.monotonic()
        if not self._map_dirty or (not force and now - self._map_logged_at < MAP_INTERVAL_S):
            return
        t0 = time.thread_time()
        rr, rec, m = self.rr, self.rec, self.model
        if self._frame_time is not None:
            set_frame_time(rec, *self._frame_time)
        _, pos, counts = m.point_arrays()
        rec.log("world/map_points", rr.Points3D(pos, colors=observation_colors(counts), radii=[-2.0]))
        _, centres = m.keyframe_arrays()
        rec.log("world/keyframes", rr.Points3D(centres, colors=[[255, 0, 255]], radii=[-4.0]))
        for name, segs, color in (("spanning_tree", m.spanning_tree_edges(), [0, 200, 0]),
                                  ("covisibility", m.covisibility_edges(), [80, 80, 255]),
                                  ("loops", m.loop_edges(), [255, 0, 0])):
            rec.log(f"world/graph/{name}", rr.LineStrips3D(segs, colors=[color], radii=[-1.0]))
        self._map_dirty = False
        self._map_logged_at = now
        self.map_logs += 1
        self.map_log_s += time.thread_time() - t0
