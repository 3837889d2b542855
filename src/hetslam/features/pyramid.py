"""Scale pyramid of ORB-SLAM2's ORBextractor: per-level scales, sigmas, feature budgets, images."""

from __future__ import annotations

import cv2
import numpy as np

from hetslam.features.errors import FeatureError


def level_scales(scale_factor: float, n_levels: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(scale_factors, level_sigma2, inv_level_sigma2), each (n_levels,): scale_factor**l, its square,
    and the inverse square (ORB-SLAM2 mvScaleFactor, mvLevelSigma2, mvInvLevelSigma2)."""
    if not scale_factor > 1.0:
        raise FeatureError(f"scale_factor must be > 1, got {scale_factor}")
    if n_levels < 1:
        raise FeatureError(f"n_levels must be >= 1, got {n_levels}")
    scale = float(scale_factor) ** np.arange(n_levels, dtype=np.float64)
    sigma2 = scale * scale
    return scale, sigma2, 1.0 / sigma2


def features_per_level(n_features: int, scale_factor: float, n_levels: int) -> np.ndarray:
    """Feature budget per level, a geometric series whose ratio is 1/scale_factor (the area of a level
    shrinks by scale_factor**2 but ORB-SLAM2 uses the linear factor); the last level takes the rest."""
    factor = 1.0 / scale_factor
    per_scale = n_features * (1.0 - factor) / (1.0 - factor**n_levels)
    budget = np.zeros(n_levels, dtype=np.int64)
    total = 0
    for level in range(n_levels - 1):
        budget[level] = int(np.floor(per_scale + 0.5))  # cvRound
        total += budget[level]
        per_scale *= factor
    budget[-1] = max(n_features - total, 0)
    return budget


def level_sizes(width: int, height: int, scale_factors: np.ndarray) -> list[tuple[int, int]]:
    """(width, height) of each level: cvRound(size / scale), as ORB-SLAM2 ComputePyramid."""
    return [(int(np.floor(width / s + 0.5)), int(np.floor(height / s + 0.5))) for s in scale_factors]


def build_pyramid(gray: np.ndarray, scale_factors: np.ndarray) -> list[np.ndarray]:
    """Level images; level l is resized (bilinear) from level l-1, as ORB-SLAM2 does."""
    h, w = gray.shape
    sizes = level_sizes(w, h, scale_factors)
    levels = [gray]
    for size in sizes[1:]:
        levels.append(cv2.resize(levels[-1], size, interpolation=cv2.INTER_LINEAR))
    return levels


def level_to_image(x: np.ndarray, y: np.ndarray, level_shape: tuple[int, ...], image_shape: tuple[int, ...]) -> np.ndarray:
    """(N,2) level-0 pixel coordinates of pixels (x, y) of a pyramid level of shape level_shape.

    cv2.resize (each level from the one before) aligns pixel centres: level pixel x covers level-0
    [(x + 0.5) r - 0.5] with r = width_0 / width_level (the ratio of the rounded sizes, per axis,
    telescoping over the levels). ORB-SLAM2 multiplies by scaleFactor**level instead, which puts a
    level-l keypoint 0.5 (r - 1) px up and left of where it is seen (1.3 px at level 7 with 1.2**7)
    plus a rounding-size error of up to 0.7 px at the image edge: a bias the same in every image,
    which bundle adjustment cannot average out."""
    rx = image_shape[1] / level_shape[1]
    ry = image_shape[0] / level_shape[0]
    return np.stack([(x + 0.5) * rx - 0.5, (y + 0.5) * ry - 0.5], 1).astype(np.float64)
