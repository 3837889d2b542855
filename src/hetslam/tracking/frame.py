"""A tracked frame: its ORB keypoints (raw and undistorted), pose, and map-point associations."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Frame:
    index: int
    timestamp: float
    uv: np.ndarray  # (N,2) raw pixels
    uvu: np.ndarray  # (N,2) undistorted pixels
    octave: np.ndarray
    angle: np.ndarray
    desc: np.ndarray  # (N,32) uint8
    T_cw: np.ndarray | None = None
    point_ids: np.ndarray = field(default=None)  # (N,) int64, -1 where none
    outlier: np.ndarray = field(default=None)  # (N,) bool
    # (N,) bool: keypoints whose map point the pose optimization rejected (their point_ids are -1
    # then, as ORB-SLAM2 discards them); only observers (the viewer) read it
    pose_outliers: np.ndarray = field(default=None)
    ref_kf: int = -1
    T_cr: np.ndarray | None = None  # pose relative to ref_kf, to re-place the frame after BA

    def __post_init__(self) -> None:
        if self.point_ids is None:
            self.point_ids = np.full(len(self.uv), -1, np.int64)
        if self.outlier is None:
            self.outlier = np.zeros(len(self.uv), bool)
        if self.pose_outliers is None:
            self.pose_outliers = np.zeros(len(self.uv), bool)

    @property
    def n(self) -> int:
        return len(self.uv)

    @property
    def center(self) -> np.ndarray:
        R, t = self.T_cw[:3, :3], self.T_cw[:3, 3]
        return -R.T @ t

    def matched(self) -> np.ndarray:
        """Indices of keypoints that carry a map point and are not outliers."""
        return np.flatnonzero((self.point_ids >= 0) & ~self.outlier)
