"""Synthetic images for the features tests (a module of helpers, not a test file)."""

import cv2
import numpy as np


def texture(h: int = 370, w: int = 1226, seed: int = 0) -> np.ndarray:
    """Blob texture with corners everywhere: random noise, upsampled and smoothed, contrast stretched."""
    rng = np.random.default_rng(seed)
    small = rng.random((h // 6 + 2, w // 6 + 2)).astype(np.float32)
    img = cv2.resize(small, (w + 12, h + 12), interpolation=cv2.INTER_CUBIC)[6:6 + h, 6:6 + w]
    img += 0.15 * rng.random((h, w)).astype(np.float32)
    img = cv2.GaussianBlur(img, (0, 0), 1.0)
    img = (img - img.min()) / (img.max() - img.min())
    return (img * 255).astype(np.uint8)


def warp(img: np.ndarray, H: np.ndarray, size: tuple[int, int] | None = None) -> np.ndarray:
    h, w = img.shape
    return cv2.warpPerspective(img, H, size or (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101)


def similarity(angle_deg: float, scale: float, center: tuple[float, float], shift=(0.0, 0.0)) -> np.ndarray:
    A = cv2.getRotationMatrix2D(center, angle_deg, scale)
    A[:, 2] += shift
    return np.vstack([A, [0, 0, 1]])


def apply_h(H: np.ndarray, uv: np.ndarray) -> np.ndarray:
    p = np.column_stack([uv, np.ones(len(uv))]) @ H.T
    return p[:, :2] / p[:, 2:]
