"""Keypoint orientation by intensity centroid (ORB-SLAM2 IC_Angle) on the circular patch of radius 15."""

from __future__ import annotations

from functools import lru_cache

import numpy as np

HALF_PATCH_SIZE = 15
PATCH_SIZE = 31


def circle_umax(half_patch: int = HALF_PATCH_SIZE) -> np.ndarray:
    """Half-width of the circular patch at each row offset v = 0..half_patch, built as ORB-SLAM2's
    ORBextractor constructor does (round sqrt for the lower rows, then mirrored so the shape is
    symmetric under transposition)."""
    umax = np.zeros(half_patch + 2, np.int64)
    vmax = int(np.floor(half_patch * np.sqrt(2.0) / 2 + 1))
    vmin = int(np.ceil(half_patch * np.sqrt(2.0) / 2))
    hp2 = half_patch * half_patch
    for v in range(vmax + 1):
        umax[v] = int(np.floor(np.sqrt(hp2 - v * v) + 0.5))
    v0 = 0
    for v in range(half_patch, vmin - 1, -1):
        while umax[v0] == umax[v0 + 1]:
            v0 += 1
        umax[v] = v0
        v0 += 1
    return umax[: half_patch + 1]


@lru_cache(maxsize=1)
def _moment_weights() -> np.ndarray:
    """(31*31, 2) float32: column 0 = u, column 1 = v inside the circle, 0 outside."""
    umax = circle_umax()
    du, dv = np.meshgrid(np.arange(-HALF_PATCH_SIZE, HALF_PATCH_SIZE + 1), np.arange(-HALF_PATCH_SIZE, HALF_PATCH_SIZE + 1))
    inside = np.abs(du) <= umax[np.abs(dv)]
    w = np.stack([du * inside, dv * inside], axis=-1).reshape(-1, 2).astype(np.float32)
    w.setflags(write=False)
    return w


def ic_angles(image: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Orientation in degrees [0,360) of the intensity centroid around integer pixels (x, y) of one
    level image: atan2(m01, m10) with m10 = sum u I, m01 = sum v I over the circle (v down). Points
    must lie at least HALF_PATCH_SIZE px inside the image."""
    if len(x) == 0:
        return np.zeros(0)
    windows = np.lib.stride_tricks.sliding_window_view(image, (PATCH_SIZE, PATCH_SIZE))
    patches = windows[y - HALF_PATCH_SIZE, x - HALF_PATCH_SIZE].reshape(len(x), -1).astype(np.float32)
    m = patches @ _moment_weights()
    angle = np.degrees(np.arctan2(m[:, 1].astype(np.float64), m[:, 0].astype(np.float64)))
    angle = np.where(angle < 0.0, angle + 360.0, angle)
    return np.where(angle >= 360.0, 0.0, angle)
