"""Epipolar-constrained matching between two keyframes through descriptor nearest neighbours: the
triangulation matcher of local mapping (mapping/new_points.py).

ORB-SLAM2's SearchForTriangulation compares only keypoints that share a vocabulary node. Without
one, testing every pair against the epipolar band is quadratic in Python-visible work; instead each
free keypoint of keyframe 1 takes its k nearest free keypoints of keyframe 2 by Hamming distance
(one cv2.batchDistance call, all in C++), and the epipolar band, the epipole distance, the distance
threshold and the ratio test are applied to those candidates in order of distance.
"""

from __future__ import annotations

import cv2
import numpy as np

from hetslam.features.errors import FeatureError
from hetslam.features.matching import TH_LOW, _drop_inconsistent_rotation
from hetslam.features.selection import unique_targets

CHI2_EPIPOLAR = 3.84  # chi-square 95 %, 1 dof (CheckDistEpipolarLine)
EPIPOLE_MIN_DIST2 = 100.0  # ORB-SLAM2: reject kp2 with |kp2 - e|^2 < 100 * scaleFactor[octave]


def search_for_triangulation_knn(kp1, kp2, F12: np.ndarray, epipole_in_2: np.ndarray, level_sigma2: np.ndarray,
                                 scale_factors: np.ndarray, free1: np.ndarray, free2: np.ndarray, th: int = TH_LOW,
                                 nn_ratio: float | None = 0.6, check_orientation: bool = False,
                                 k: int = 8) -> np.ndarray:
    """Pairs (K,2) of indices into kp1, kp2 that satisfy x1' F12 x2 = 0 within the ORB-SLAM2 band.

    The ratio test compares the best and second best candidates that pass the geometric tests."""
    F12 = np.asarray(F12, np.float64)
    if F12.shape != (3, 3):
        raise FeatureError(f"search_for_triangulation_knn: F12 must be (3,3), got {F12.shape}")
    e = np.asarray(epipole_in_2, np.float64).reshape(2)
    i1 = np.flatnonzero(np.asarray(free1, bool))
    i2 = np.flatnonzero(np.asarray(free2, bool))
    p2 = kp2.points[i2]
    far = ((p2 - e) ** 2).sum(1) >= EPIPOLE_MIN_DIST2 * np.asarray(scale_factors)[kp2.octave[i2]]
    i2 = i2[far]
    empty = np.zeros((0, 2), np.int64)
    if len(i1) == 0 or len(i2) == 0:
        return empty
    kk = min(k, len(i2))
    dist, nn = cv2.batchDistance(kp1.desc[i1], kp2.desc[i2], cv2.CV_32S, normType=cv2.NORM_HAMMING, K=kk)
    dist = dist.astype(np.int64)
    nn = nn.astype(np.int64)
    lines = np.column_stack([kp1.points[i1], np.ones(len(i1))]) @ F12  # (a, b, c) of the line in image 2
    cand = kp2.points[i2[nn]]  # (n1, kk, 2)
    num = lines[:, None, 0] * cand[..., 0] + lines[:, None, 1] * cand[..., 1] + lines[:, None, 2]
    den = (lines[:, 0] ** 2 + lines[:, 1] ** 2)[:, None]
    band = CHI2_EPIPOLAR * np.asarray(level_sigma2)[kp2.octave[i2[nn]]]
    ok = (num * num < band * den) & (den > 0) & (nn >= 0)
    # rows are sorted by distance: the first geometric candidate is the best, the next the second best
    first = np.argmax(ok, axis=1)
    has = ok[np.arange(len(i1)), first]
    ok2 = ok.copy()
    ok2[np.arange(len(i1)), first] = False
    second = np.argmax(ok2, axis=1)
    has2 = ok2[np.arange(len(i1)), second]
    rows = np.arange(len(i1))
    best_d = np.where(has, dist[rows, first], np.iinfo(np.int64).max)
    second_d = np.where(has2, dist[rows, second], np.iinfo(np.int64).max)
    good = has & (best_d <= th)
    if nn_ratio is not None:
        good &= best_d < nn_ratio * second_d
    match = np.where(good, nn[rows, first], -1)
    match = unique_targets(match, np.where(good, best_d, 0))
    if check_orientation:
        match = _drop_inconsistent_rotation(match, kp1.angle[i1], kp2.angle[i2])
    sel = np.flatnonzero(match >= 0)
    return np.column_stack([i1[sel], i2[match[sel]]]).astype(np.int64) if len(sel) else empty
