"""Keyframes and map points: plain data; the Map keeps them consistent."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hetslam.features import FeatureGrid


@dataclass
class KeyFrame:
    id: int
    frame_index: int
    timestamp: float
    T_cw: np.ndarray  # 4x4
    uv: np.ndarray  # (N,2) raw pixels
    uvu: np.ndarray  # (N,2) undistorted pixels
    octave: np.ndarray  # (N,)
    angle: np.ndarray  # (N,)
    desc: np.ndarray  # (N,32) uint8
    point_ids: np.ndarray  # (N,) int64, -1 where no map point
    bad: bool = False

    @property
    def n(self) -> int:
        return len(self.uv)

    @property
    def center(self) -> np.ndarray:
        """Camera centre in the world (Ow = -R^T t), cached per pose object: poses are replaced, never
        modified in place."""
        cache = self.__dict__.get("_center")
        if cache is None or cache[0] is not self.T_cw:
            R, t = self.T_cw[:3, :3], self.T_cw[:3, 3]
            cache = (self.T_cw, -R.T @ t)
            self.__dict__["_center"] = cache
        return cache[1]

    def tracked_points(self) -> np.ndarray:
        return self.point_ids[self.point_ids >= 0]


@dataclass
class MapPoint:
    id: int
    pos: np.ndarray  # (3,) world
    desc: np.ndarray  # (32,) uint8, the representative descriptor
    first_kf: int  # id of the keyframe that created it
    ref_kf: int
    normal: np.ndarray = field(default_factory=lambda: np.zeros(3))
    min_dist: float = 0.0
    max_dist: float = 0.0
    observations: dict[int, int] = field(default_factory=dict)  # kf id -> keypoint index
    visible: int = 1
    found: int = 1
    bad: bool = False

    @property
    def n_obs(self) -> int:
        return len(self.observations)

    def found_ratio(self) -> float:
        return self.found / max(self.visible, 1)


class KeypointsView:
    """A keyframe or frame seen through the Keypoints interface the matchers take (undistorted pixels)."""

    def __init__(self, f) -> None:
        self.uv = self.uvu = self.points = f.uvu
        self.octave, self.angle, self.desc = f.octave, f.angle, f.desc

    def __len__(self) -> int:
        return len(self.uvu)


def grid_of(f, bounds) -> FeatureGrid:
    """The keypoint assignment grid of a frame or keyframe, built once (keypoints never change)."""
    g = f.__dict__.get("_grid")
    if g is None:
        g = FeatureGrid(f.uvu, f.octave, bounds)
        f.__dict__["_grid"] = g
    return g
