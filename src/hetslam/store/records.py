"""What the store holds per run, as plain dataclasses (no SQL, no wire types)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hetslam.errors import HetslamError


class StoreError(HetslamError):
    """The store file cannot be opened or written, or a record is inconsistent."""


# DROPPED: a frame the tracker never saw, because a fresher one replaced it (live input)
TRACKING_STATES = ("SYSTEM_NOT_READY", "NO_IMAGES_YET", "NOT_INITIALIZED", "INITIALIZING", "OK", "LOST", "DROPPED")


@dataclass(frozen=True)
class PoseRecord:
    """One frame's outcome: its pose T_wc (camera -> world) or, when it has none, why not."""

    frame_index: int
    timestamp: float
    T_wc: np.ndarray | None  # (4,4) float64; None when state is not OK
    state: str  # one of TRACKING_STATES
    reason: str = ""
    keyframe_id: int = -1  # >= 0 when this frame became a keyframe
    # The pose relative to the frame's reference keyframe (T_cw = T_cr @ T_cw(ref_kf)); with it the
    # store places the frame on the keyframe's latest pose (SqliteStore.trajectory). -1 / None: none.
    ref_kf: int = -1
    T_cr: np.ndarray | None = None


@dataclass(frozen=True)
class KeyframeRecord:
    kf_id: int
    frame_index: int
    timestamp: float
    T_wc: np.ndarray  # latest pose (after local BA / loop correction)


@dataclass(frozen=True)
class LoopRecord:
    """One loop the mapper closed: keyframe kf_id (frame frame_index) onto the earlier loop_kf."""

    kf_id: int
    loop_kf: int
    frame_index: int
    loop_frame_index: int
    matches: int  # map point matches of the corrected Sim(3)
    scale: float  # the Sim(3)'s scale (1 = no scale drift)
    detail: dict = field(default_factory=dict)  # the rest of the loop closer's record and timings (JSON)
    closed_at: float = 0.0  # unix seconds when the store received it


@dataclass(frozen=True)
class RunStatus:
    run: str
    state: str
    reason: str = ""
    frames_seen: int = 0
    frames_lost: int = 0
    keyframes: int = 0
    map_points: int = 0
    last_frame_index: int = -1
    timestamp: float = 0.0  # of the last frame
    updated_at: float = 0.0  # unix seconds when the store received it
    frames_dropped: int = 0  # frames a fresher one replaced before they were tracked (live input)
    keyframes_pending: int = 0  # keyframes sent to the mapper, not yet processed


@dataclass(frozen=True)
class RunSummary:
    run: str
    frames: int  # pose records (posed or not)
    posed_frames: int
    keyframes: int
    map_points: int
    first_timestamp: float | None
    last_timestamp: float | None
    state: str | None  # from the latest status, None if none was stored
    updated_at: float


def check_state(state: str) -> str:
    if state not in TRACKING_STATES:
        raise StoreError(f"tracking state {state!r} is not one of {', '.join(TRACKING_STATES)}")
    return state


def check_pose(T: np.ndarray, what: str) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise StoreError(f"{what}: expected a finite (4,4) transform, got shape {T.shape}")
    return T
