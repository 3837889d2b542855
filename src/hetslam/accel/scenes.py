"""Two-view test scenes with known geometry, for the accel tests and benchmarks (seeded, pure)."""

from __future__ import annotations

import numpy as np

# TUM fr1 intrinsics (the FACTS.md benchmark scene)
K_TUM1 = np.array([[517.3, 0.0, 318.6], [0.0, 516.5, 255.3], [0.0, 0.0, 1.0]])


def _rot(axis_angle: np.ndarray) -> np.ndarray:
    th = np.linalg.norm(axis_angle)
    if th == 0:
        return np.eye(3)
    k = axis_angle / th
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * Kx + (1 - np.cos(th)) * Kx @ Kx


def two_view_scene(n: int, planar: float = 0.0, outliers: float = 0.0, noise_px: float = 1.0, seed: int = 0,
                   K: np.ndarray = K_TUM1, width: int = 640, height: int = 480):  # fmt: skip
    """-> x1, x2 (n,2) pixels, is_outlier (n,) bool.

    `planar` is the fraction of points on a plane (z = 3 m, tilted); the rest fill a 2-6 m depth
    box. Camera 2 is rotated ~3 deg and translated ~0.3 m. A fraction `outliers` of x2 is replaced by
    uniform random pixels. Gaussian noise of noise_px is added to both images.
    """
    rng = np.random.default_rng(seed)
    R = _rot(rng.normal(0, 0.05, 3))
    t = np.array([0.3, 0.05, 0.05]) + rng.normal(0, 0.02, 3)
    Kinv = np.linalg.inv(K)
    uv = np.column_stack([rng.uniform(20, width - 20, n), rng.uniform(20, height - 20, n), np.ones(n)])
    rays = uv @ Kinv.T
    n_plane = int(round(planar * n))
    depth = rng.uniform(2.0, 6.0, n)
    normal = np.array([0.1, -0.2, 1.0])
    normal /= np.linalg.norm(normal)
    depth[:n_plane] = 3.0 / (rays[:n_plane] @ normal)  # ray * d on the plane normal . X = 3
    X = rays * depth[:, None]
    Xc2 = X @ R.T + t
    p2 = Xc2 @ K.T
    x2 = p2[:, :2] / p2[:, 2:3]
    x1 = uv[:, :2].copy()
    x1 += rng.normal(0, noise_px, x1.shape)
    x2 += rng.normal(0, noise_px, x2.shape)
    is_out = np.zeros(n, dtype=bool)
    n_out = int(round(outliers * n))
    if n_out:
        idx = rng.choice(n, n_out, replace=False)
        x2[idx] = np.column_stack([rng.uniform(0, width, n_out), rng.uniform(0, height, n_out)])
        is_out[idx] = True
    return x1, x2, is_out
