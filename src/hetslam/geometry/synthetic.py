"""Synthetic two-view scenes with known ground truth, for tests and benchmarks of the geometry,
initializer and optimizer blocks."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hetslam.geometry.poses import make_pose, so3_exp

# TUM fr1 intrinsics (ORB-SLAM2's TUM1.yaml), a common monocular test camera.
K_TUM1 = np.array([[517.306408, 0.0, 318.643040], [0.0, 516.469215, 255.313989], [0.0, 0.0, 1.0]])
IMAGE_SIZE = (640, 480)


@dataclass(frozen=True)
class TwoViewScene:
    K: np.ndarray
    R21: np.ndarray
    t21: np.ndarray
    points: np.ndarray     # (N,3) true points in frame 1
    x1: np.ndarray         # (N,2) pixels in frame 1 (noisy)
    x2: np.ndarray         # (N,2) pixels in frame 2 (noisy, outliers replaced)
    outlier: np.ndarray    # (N,) bool, True where x2 was replaced by a random pixel

    @property
    def T21(self) -> np.ndarray:
        return make_pose(self.R21, self.t21)


def project(K, points_c):
    return np.stack([K[0, 0] * points_c[:, 0] / points_c[:, 2] + K[0, 2],
                     K[1, 1] * points_c[:, 1] / points_c[:, 2] + K[1, 2]], axis=1)


def two_view_scene(n: int = 500, planar: bool = False, noise_px: float = 0.5, outlier_ratio: float = 0.2,
                   rotation_deg=(2.0, -4.0, 1.0), translation=(0.6, 0.05, 0.1), seed: int = 0,
                   K: np.ndarray = K_TUM1) -> TwoViewScene:
    """n matches of points 3-8 m ahead (or on a tilted plane at ~4 m) seen from identity and (R21, t21)."""
    rng = np.random.default_rng(seed)
    R21 = so3_exp(np.radians(np.asarray(rotation_deg, dtype=float)))
    t21 = np.asarray(translation, dtype=float)
    w, h = IMAGE_SIZE
    pts = []
    while sum(len(p) for p in pts) < n:
        m = 4 * n
        uv = rng.uniform([0, 0], [w, h], size=(m, 2))
        rays = np.column_stack([(uv[:, 0] - K[0, 2]) / K[0, 0], (uv[:, 1] - K[1, 2]) / K[1, 1], np.ones(m)])
        if planar:
            # plane n.X = d with normal tilted 20 deg about y: depth along each ray = d / (n . ray)
            nrm = np.array([np.sin(np.radians(20)), 0.0, np.cos(np.radians(20))])
            depth = 4.0 / (rays @ nrm)
        else:
            depth = rng.uniform(3.0, 8.0, size=m)
        X = rays * depth[:, None]
        X2 = X @ R21.T + t21
        u2 = project(K, X2)
        keep = (X2[:, 2] > 0.5) & (u2[:, 0] >= 0) & (u2[:, 0] < w) & (u2[:, 1] >= 0) & (u2[:, 1] < h)
        pts.append(X[keep])
    X = np.concatenate(pts)[:n]
    x1 = project(K, X) + rng.normal(0.0, noise_px, size=(n, 2))
    x2 = project(K, X @ R21.T + t21) + rng.normal(0.0, noise_px, size=(n, 2))
    outlier = rng.random(n) < outlier_ratio
    x2[outlier] = rng.uniform([0, 0], [w, h], size=(int(outlier.sum()), 2))
    return TwoViewScene(K.copy(), R21, t21, X, x1, x2, outlier)
