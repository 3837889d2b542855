"""Vectorized projection of map points into a frame: ORB-SLAM2's Frame::isInFrustum for many points."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hetslam.camera import PinholeCamera
from hetslam.map.pyramid import ScalePyramid


@dataclass
class Projection:
    visible: np.ndarray  # (M,) bool: in front, inside the image, in the scale range, viewed within 60 deg
    uv: np.ndarray  # (M,2) projected undistorted pixels
    level: np.ndarray  # (M,) predicted pyramid level
    view_cos: np.ndarray  # (M,) cosine between the viewing ray and the point's mean normal
    depth: np.ndarray  # (M,)


def project_points(
    pos: np.ndarray,
    T_cw: np.ndarray,
    camera: PinholeCamera,
    pyramid: ScalePyramid,
    normal: np.ndarray | None = None,
    min_dist: np.ndarray | None = None,
    max_dist: np.ndarray | None = None,
    min_view_cos: float = 0.5,
) -> Projection:
    pc = pos @ T_cw[:3, :3].T + T_cw[:3, 3]
    depth = pc[:, 2]
    front = depth > 1e-9
    safe = np.where(front, depth, 1.0)
    uv = np.stack([camera.fx * pc[:, 0] / safe + camera.cx, camera.fy * pc[:, 1] / safe + camera.cy], axis=1)
    x0, x1, y0, y1 = camera.image_bounds()
    visible = front & (uv[:, 0] >= x0) & (uv[:, 0] < x1) & (uv[:, 1] >= y0) & (uv[:, 1] < y1)
    center = -T_cw[:3, :3].T @ T_cw[:3, 3]
    po = pos - center
    dist = np.linalg.norm(po, axis=1)
    view_cos = np.ones(len(pos))
    level = np.zeros(len(pos), np.int64)
    if max_dist is not None:
        visible &= (dist >= 0.8 * min_dist) & (dist <= 1.2 * max_dist)
        level = pyramid.predict_level(dist, max_dist)
    if normal is not None:
        view_cos = np.einsum("ij,ij->i", po, normal) / np.maximum(dist, 1e-12)
        visible &= view_cos >= min_view_cos
    return Projection(visible, uv, level, view_cos, depth)
