"""Messages between the tracker and the mapper. Arrays are copies: sender and receiver never share state."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class KeyFrameState:
    id: int
    frame_index: int
    timestamp: float
    T_cw: np.ndarray
    uv: np.ndarray
    uvu: np.ndarray
    octave: np.ndarray
    angle: np.ndarray
    desc: np.ndarray
    point_ids: np.ndarray
    parent: int = -1


@dataclass
class PointState:
    id: int
    pos: np.ndarray
    desc: np.ndarray
    normal: np.ndarray
    min_dist: float
    max_dist: float
    first_kf: int
    ref_kf: int


@dataclass
class NewKeyFrame:
    """Tracker -> mapper: a keyframe with its associations, and point visibility counts since the last one."""

    run: str
    keyframe: KeyFrameState
    visible_delta: dict[int, int] = field(default_factory=dict)
    found_delta: dict[int, int] = field(default_factory=dict)


@dataclass
class InitialMap:
    """Tracker -> mapper: the two keyframes and the points of a successful map initialization."""

    run: str
    keyframes: list[KeyFrameState]
    points: list[PointState]


@dataclass
class MapUpdate:
    """Mapper -> tracker: everything that changed since the previous update, sequence-numbered."""

    run: str
    seq: int
    keyframes: list[KeyFrameState] = field(default_factory=list)
    points: list[PointState] = field(default_factory=list)
    removed_points: list[int] = field(default_factory=list)
    removed_keyframes: list[int] = field(default_factory=list)
    replaced_points: dict[int, int] = field(default_factory=dict)
    processed_keyframe: int = -1  # id of the keyframe whose processing produced this update


@dataclass
class ResetMap:
    """Tracker -> mapper: the tracker lost a young map and starts over; drop the run's map."""

    run: str
