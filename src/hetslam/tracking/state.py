"""Tracking states and the per-frame result the tracker reports."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np


class TrackingState(str, Enum):
    NOT_INITIALIZED = "NOT_INITIALIZED"  # waiting for a first frame with enough keypoints
    INITIALIZING = "INITIALIZING"  # have a reference frame, trying two-view initialization
    OK = "OK"
    LOST = "LOST"


@dataclass
class TrackResult:
    index: int
    timestamp: float
    state: TrackingState
    reason: str = ""
    T_cw: np.ndarray | None = None
    n_tracked: int = 0
    new_keyframe: int = -1
    ref_kf: int = -1  # the frame's pose is T_cr @ T_cw(ref_kf): it follows its keyframe through BA
    T_cr: np.ndarray | None = None
    timings_ms: dict[str, float] = field(default_factory=dict)
