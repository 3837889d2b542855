"""More point matches between two keyframes under a Sim(3) (ORB-SLAM2 ORBmatcher::SearchBySim3).

After the Sim(3) RANSAC of a loop candidate, ORB-SLAM2 looks for the map points the first matching
missed: each keyframe's unmatched map points are mapped by the Sim(3) into the other keyframe,
projected, and matched to the keypoints within th x scale of the predicted pyramid level (levels
l-1 and l), best descriptor distance <= TH_HIGH; only matches found from both sides are kept. The
Sim(3) optimization then runs on these matches together with the RANSAC inliers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hetslam.camera import PinholeCamera
from hetslam.errors import DegenerateGeometryError
from hetslam.features import FeatureGrid, TH_HIGH, search_by_projection

SEARCH_BY_SIM3_TH = 7.5  # LoopClosing::ComputeSim3: SearchBySim3(mpCurrentKF, pKF, matches, s, R, t, 7.5)


@dataclass(frozen=True)
class Sim3SearchSide:
    """One keyframe's map points for SearchBySim3: kp (M,) keypoint index of each point in this
    keyframe, X (M,3) the point in this keyframe's camera coordinates, desc (M,32) the point's
    descriptor, min_dist / max_dist (M,) its scale-invariance distances (MapPoint::GetMin/
    MaxDistanceInvariance come from these: 0.8 min, 1.2 max); keypoints (the keyframe's Keypoints
    view: uvu, octave, desc) and grid its assignment grid."""

    kp: np.ndarray
    X: np.ndarray
    desc: np.ndarray
    min_dist: np.ndarray
    max_dist: np.ndarray
    keypoints: object
    grid: FeatureGrid


def _one_way(src: Sim3SearchSide, dst: Sim3SearchSide, sR: np.ndarray, t: np.ndarray, camera: PinholeCamera,
             scale_factors: np.ndarray, log_scale: float, th: float, src_taken: np.ndarray,
             dst_taken: np.ndarray) -> np.ndarray:
    """(M_src,) keypoint index in dst matched to each src point, -1 none."""
    out = np.full(len(src.kp), -1, np.int64)
    cand = np.flatnonzero(~src_taken[src.kp])
    if len(cand) == 0:
        return out
    Xd = src.X[cand] @ sR.T + t
    z = Xd[:, 2]
    front = z > 0
    zs = np.where(front, z, 1.0)
    uv = np.stack([camera.fx * Xd[:, 0] / zs + camera.cx, camera.fy * Xd[:, 1] / zs + camera.cy], axis=1)
    x0, x1, y0, y1 = camera.image_bounds()
    dist = np.linalg.norm(Xd, axis=1)
    ok = (front & (uv[:, 0] >= x0) & (uv[:, 0] < x1) & (uv[:, 1] >= y0) & (uv[:, 1] < y1)
          & (dist >= 0.8 * src.min_dist[cand]) & (dist <= 1.2 * src.max_dist[cand]))
    sel = np.flatnonzero(ok)
    if len(sel) == 0:
        return out
    ratio = src.max_dist[cand[sel]] / np.maximum(dist[sel], 1e-12)  # MapPoint::PredictScale
    level = np.clip(np.ceil(np.log(np.maximum(ratio, 1e-12)) / log_scale), 0, len(scale_factors) - 1).astype(np.int64)
    m, _ = search_by_projection(uv[sel], th * scale_factors[level], level - 1, level, src.desc[cand[sel]],
                                dst.keypoints, dst_taken, th=TH_HIGH, grid=dst.grid)
    out[cand[sel]] = m
    return out


def search_by_sim3(side1: Sim3SearchSide, side2: Sim3SearchSide, s: float, R: np.ndarray, t: np.ndarray,
                   camera: PinholeCamera, scale_factors: np.ndarray, matched1: np.ndarray, matched2: np.ndarray,
                   th: float = SEARCH_BY_SIM3_TH) -> tuple[np.ndarray, np.ndarray]:
    """New mutual matches (kp1 (K,), kp2 (K,)) between keyframes 1 and 2, keypoint indices.

    (s, R, t) takes camera-1 points to camera 2 (X2 ~ s R X1 + t, as sim3_ransac); matched1 (N1,) /
    matched2 (N2,) bool mark each keyframe's keypoints already matched (they are neither searched
    from nor matched to). A point of keyframe 1 matched to keypoint k2 counts only when keypoint k2's
    own point, mapped back by the inverse Sim(3), is matched to the first point's keypoint.
    """
    R = np.asarray(R, np.float64)
    t = np.asarray(t, np.float64).reshape(3)
    if not (np.isfinite(s) and s > 0) or R.shape != (3, 3):
        raise DegenerateGeometryError(f"search_by_sim3 needs a positive scale and a 3x3 rotation, got s={s}, R {R.shape}")
    sf = np.asarray(scale_factors, np.float64)
    log_scale = float(np.log(sf[1])) if len(sf) > 1 else 1.0
    m12 = _one_way(side1, side2, s * R, t, camera, sf, log_scale, th, matched1, matched2)
    m21 = _one_way(side2, side1, R.T / s, -(R.T @ t) / s, camera, sf, log_scale, th, matched2, matched1)
    back = np.full(len(matched2), -1, np.int64)  # keypoint of kf2 -> keypoint of kf1 its point matched
    back[side2.kp] = m21
    has = np.flatnonzero(m12 >= 0)
    kp1, kp2 = side1.kp[has], m12[has]
    mutual = back[kp2] == kp1
    return kp1[mutual], kp2[mutual]


__all__ = ["SEARCH_BY_SIM3_TH", "Sim3SearchSide", "search_by_sim3"]
