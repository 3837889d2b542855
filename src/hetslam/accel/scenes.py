"""Two-view scenes with known geometry (seeded, pure): the one generator of the accel, geometry,
initializer and optimizer tests and of `hetslam bench`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# TUM fr1 intrinsics as ORB-SLAM2's TUM1.yaml gives them (hetslam/settings/TUM1.yaml), the camera of
# the benchmark and test scenes
K_TUM1 = np.array([[517.306408, 0.0, 318.643040], [0.0, 516.469215, 255.313989], [0.0, 0.0, 1.0]])
IMAGE_SIZE = (640, 480)


@dataclass(frozen=True)
class TwoViewScene:
    """Matches x1 <-> x2 of true points seen from frame 1 (identity) and frame 2 (R21, t21).
    Unpacks as `x1, x2, is_outlier = two_view_scene(...)`."""

    K: np.ndarray
    R21: np.ndarray
    t21: np.ndarray
    points: np.ndarray  # (N,3) true points in frame 1
    x1: np.ndarray  # (N,2) pixels in frame 1 (noisy)
    x2: np.ndarray  # (N,2) pixels in frame 2 (noisy, outliers replaced)
    outlier: np.ndarray  # (N,) bool, True where x2 was replaced by a random pixel

    @property
    def T21(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = self.R21, self.t21
        return T

    def __iter__(self):
        return iter((self.x1, self.x2, self.outlier))


def rotation(axis_angle) -> np.ndarray:
    """Rodrigues: the rotation of an axis-angle vector (rad)."""
    axis_angle = np.asarray(axis_angle, dtype=float)
    th = np.linalg.norm(axis_angle)
    if th == 0:
        return np.eye(3)
    k = axis_angle / th
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * Kx + (1 - np.cos(th)) * Kx @ Kx


def project(K: np.ndarray, points_c: np.ndarray) -> np.ndarray:
    """(N,3) camera-frame points -> (N,2) pixels (pinhole, no distortion)."""
    return np.stack([K[0, 0] * points_c[:, 0] / points_c[:, 2] + K[0, 2],
                     K[1, 1] * points_c[:, 1] / points_c[:, 2] + K[1, 2]], axis=1)


def two_view_scene(n: int, planar: float = 0.0, outliers: float = 0.0, noise_px: float = 1.0, seed: int = 0,
                   K: np.ndarray = K_TUM1, width: int = IMAGE_SIZE[0], height: int = IMAGE_SIZE[1],
                   rotation_deg=None, translation=None, plane=((0.1, -0.2, 1.0), 3.0)) -> TwoViewScene:  # fmt: skip
    """n matches. `planar` is the fraction of points on the plane (normal, distance): normal . X =
    distance (default a slightly tilted plane 3 m ahead; True: all points),
    the rest fill a 2-6 m depth box. Camera 2 is rotated ~3 deg and translated ~0.3 m at random, or
    by rotation_deg (xyz axis-angle, degrees) and translation when given. A fraction `outliers` of
    x2 is replaced by uniform random pixels; Gaussian noise of noise_px is added to both images.
    """
    rng = np.random.default_rng(seed)
    R = rotation(rng.normal(0, 0.05, 3))
    t = np.array([0.3, 0.05, 0.05]) + rng.normal(0, 0.02, 3)
    if rotation_deg is not None:  # drawn above all the same: the rest of a seed's scene stays as it was
        R = rotation(np.radians(np.asarray(rotation_deg, dtype=float)))
    if translation is not None:
        t = np.asarray(translation, dtype=float)
    Kinv = np.linalg.inv(K)
    uv = np.column_stack([rng.uniform(20, width - 20, n), rng.uniform(20, height - 20, n), np.ones(n)])
    rays = uv @ Kinv.T
    n_plane = int(round(float(planar) * n))
    depth = rng.uniform(2.0, 6.0, n)
    normal = np.asarray(plane[0], dtype=float)
    normal = normal / np.linalg.norm(normal)
    depth[:n_plane] = plane[1] / (rays[:n_plane] @ normal)  # ray * depth on the plane
    X = rays * depth[:, None]
    x2 = project(K, X @ R.T + t)
    x1 = uv[:, :2].copy()
    x1 += rng.normal(0, noise_px, x1.shape)
    x2 += rng.normal(0, noise_px, x2.shape)
    is_out = np.zeros(n, dtype=bool)
    n_out = int(round(outliers * n))
    if n_out:
        idx = rng.choice(n, n_out, replace=False)
        x2[idx] = np.column_stack([rng.uniform(0, width, n_out), rng.uniform(0, height, n_out)])
        is_out[idx] = True
    return TwoViewScene(K.copy(), R, t, X, x1, x2, is_out)
