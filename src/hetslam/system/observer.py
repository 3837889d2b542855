"""What a run shows an observer (the viewer): per-frame views and the map messages, as copies.

The SLAM system calls an observer on the tracking thread, so an observer must only take what it is
handed and return (hetslam.viewer queues it for a thread of its own). Everything handed over is a
copy or never changed again by the run: the keypoint arrays are copied here, the image is the
dataset's own array for that frame (nothing writes to it), map messages are copies by contract
(hetslam.map.messages), and a LoopClosure record is the loop closer's finished record.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from hetslam.camera.pinhole import PinholeCamera


@dataclass(frozen=True)
class FrameView:
    """One tracked frame as an observer sees it. T_cw is None while the frame has no pose."""

    index: int
    timestamp: float
    state: str  # a TrackingState value, or DROPPED
    reason: str
    T_cw: np.ndarray | None
    n_tracked: int
    new_keyframe: int  # the keyframe id this frame became, -1 when none
    timings_ms: dict[str, float] = field(default_factory=dict)
    image: np.ndarray | None = None  # HxW or HxWx3 uint8, read only
    uv: np.ndarray | None = None  # (N,2) float32 keypoints (raw pixels)
    point_ids: np.ndarray | None = None  # (N,) int64 map point per keypoint after tracking, -1 none
    pose_outliers: np.ndarray | None = None  # (N,) bool: match rejected by the pose optimization


class RunObserver(Protocol):
    """Fed by SlamSystem (on the tracking thread: return quickly, never block)."""

    def on_start(self, run: str, camera: PinholeCamera) -> None: ...

    def on_frame(self, view: FrameView) -> None: ...

    # Optional: "module:function" that the mapper's process (the concurrent modes) applies to each
    # MapUpdate it sends; the result comes to on_map_message as `prepared`, so that the observer's own
    # work on updates is not done on the tracker's side. None: nothing prepared.
    map_update_preparer: str | None

    def on_map_message(self, msg, prepared=None) -> None:
        """InitialMap / NewKeyFrame / ResetMap (tracker -> mapper), MapUpdate (mapper -> tracker),
        LoopClosure (a loop the loop closer closed). prepared: what map_update_preparer made of msg in
        the mapper's process, or None."""

    def close(self) -> None: ...


def frame_view(res, frame, image: np.ndarray | None) -> FrameView:
    """A TrackResult and the tracker's Frame of it (None when there is none) as a FrameView."""
    uv = pids = outl = None
    if frame is not None and frame.index == res.index:
        uv = np.asarray(frame.uv, np.float32).copy()
        pids = frame.point_ids.copy()
        outl = frame.pose_outliers.copy()
    state = res.state.value if hasattr(res.state, "value") else str(res.state)
    T = None if res.T_cw is None else np.array(res.T_cw, np.float64)
    return FrameView(res.index, float(res.timestamp), state, res.reason, T, int(res.n_tracked),
                     int(res.new_keyframe), dict(res.timings_ms), image, uv, pids, outl)
