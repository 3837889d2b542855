"""A restarted tracker resumes a run from the mapper's map (services/tracker.py): the snapshot
becomes its replica, and its first relocalization gets the motion the run had.

Why the motion: after a relocalization ORB-SLAM2 tracks the next frame against the reference
keyframe from the last pose, without the constant-velocity model. On a car's forward motion
(KITTI: features move ~60 px between frames) that start is too far for the pose optimization and
the resumed run was LOST from its second frame on. A resumed run knows its motion from the map:
the relocalized pose against the newest earlier keyframe, per frame, is the velocity prior.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm, logm

from hetslam.map import Map
from hetslam.map.messages import MapUpdate


def replica_from_snapshot(snapshot: MapUpdate, pyramid, run: str) -> Map:
    """The mapper's whole map (one MapUpdate with every keyframe and point) as a tracker replica."""
    replica = Map(pyramid, run)
    replica.apply_update(snapshot)
    return replica


def velocity_prior(T_cw: np.ndarray, the_map: Map, frame_index: int) -> np.ndarray | None:
    """Per-frame motion (T_cw(i+1) T_cw(i)^-1) from the newest keyframe before frame_index to a
    frame at pose T_cw: the motion over the gap, its 1/gap power (matrix log). None without an
    earlier keyframe."""
    earlier = [k for k in the_map.keyframes.values() if k.frame_index < frame_index]
    if not earlier:
        return None
    kf = max(earlier, key=lambda k: k.frame_index)
    gap = frame_index - kf.frame_index
    step = T_cw @ np.linalg.inv(kf.T_cw)
    if gap == 1:
        return step
    v = np.real(expm(logm(step) / gap))
    v[3] = (0.0, 0.0, 0.0, 1.0)
    return v


class ResumeRelocalization:
    """The tracker's relocalize hook for a resumed run: the real relocalizer; on its first success
    the velocity prior is kept, and after that frame is tracked (`after_track`, the frame's own
    motion update sets no velocity after a relocalization) the tracker gets it and uses its motion
    model from the next frame, as if it had been tracking; then the plain hook is put back."""

    def __init__(self, relocalize):
        self.relocalize = relocalize
        self.pending: np.ndarray | None = None
        self.done = False

    def __call__(self, tracker, frame) -> bool:
        ok = self.relocalize(tracker, frame)
        if ok and not self.done:
            self.pending = velocity_prior(frame.T_cw, tracker.map, frame.index)
            self.done = True
            tracker.relocalize = self.relocalize
        return ok

    def after_track(self, tracker) -> None:
        if self.pending is not None and tracker.state.value == "OK":
            tracker.velocity = self.pending
            tracker.last_reloc_frame = -10**9  # the next frame may use the motion model
        self.pending = None
