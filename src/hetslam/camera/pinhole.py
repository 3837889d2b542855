"""Pinhole camera with OpenCV's radial-tangential distortion (k1 k2 p1 p2 k3), as ORB-SLAM2 uses it."""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np


@dataclass(frozen=True)
class PinholeCamera:
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    dist: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)
    fps: float = 30.0
    rgb: bool = True
    _cache: dict = field(default_factory=dict, compare=False, repr=False)

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def distorted(self) -> bool:
        return any(abs(d) > 0.0 for d in self.dist)

    def undistort(self, uv: np.ndarray) -> np.ndarray:
        """Pixel coordinates (N,2) of the distorted image -> undistorted pixel coordinates (N,2)."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        if not self.distorted or len(uv) == 0:
            return uv.copy()
        out = cv2.undistortPoints(uv.reshape(-1, 1, 2), self.K, np.asarray(self.dist), P=self.K)
        return out.reshape(-1, 2)

    def image_bounds(self) -> tuple[float, float, float, float]:
        """(min_x, max_x, min_y, max_y) of the undistorted image, as ORB-SLAM2's ComputeImageBounds."""
        if "bounds" not in self._cache:
            if self.distorted:
                corners = np.array([[0, 0], [self.width, 0], [0, self.height], [self.width, self.height]], float)
                c = self.undistort(corners)
                b = (min(c[0, 0], c[2, 0]), max(c[1, 0], c[3, 0]), min(c[0, 1], c[1, 1]), max(c[2, 1], c[3, 1]))
            else:
                b = (0.0, float(self.width), 0.0, float(self.height))
            self._cache["bounds"] = b
        return self._cache["bounds"]

    def project(self, points_c: np.ndarray) -> np.ndarray:
        """Camera-frame points (N,3) -> undistorted pixels (N,2). Depth must be positive (caller checks)."""
        p = np.asarray(points_c, dtype=np.float64)
        inv_z = 1.0 / p[:, 2]
        return np.stack([self.fx * p[:, 0] * inv_z + self.cx, self.fy * p[:, 1] * inv_z + self.cy], axis=1)
