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
from hetslam.features.distance import hamming_rows
from hetslam.features.selection import best_two, unique_targets

CHI2_EPIPOLAR = 3.84  # chi-square 95 %, 1 dof (CheckDistEpipolarLine)
EPIPOLE_MIN_DIST2 = 100.0  # ORB-SLAM2: reject kp2 with |kp2 - e|^2 < 100 * scaleFactor[octave]


def _candidates(caller: str, kp2, F12, epipole_in_2, scale_factors, free1, free2):
    """Both matchers' inputs: F12 checked, the epipole, the free keypoints of kp1 (i1) and those of kp2
    away from the epipole (i2; ORB-SLAM2 rejects |kp2 - e|^2 < 100 * scaleFactor[octave])."""
    F12 = np.asarray(F12, np.float64)
    if F12.shape != (3, 3):
        raise FeatureError(f"{caller}: F12 must be (3,3), got {F12.shape}")
    e = np.asarray(epipole_in_2, np.float64).reshape(2)
    i1 = np.flatnonzero(np.asarray(free1, bool))
    i2 = np.flatnonzero(np.asarray(free2, bool))
    far = ((kp2.points[i2] - e) ** 2).sum(1) >= EPIPOLE_MIN_DIST2 * np.asarray(scale_factors)[kp2.octave[i2]]
    return F12, e, i1, i2[far]


def search_for_triangulation_knn(kp1, kp2, F12: np.ndarray, epipole_in_2: np.ndarray, level_sigma2: np.ndarray,
                                 scale_factors: np.ndarray, free1: np.ndarray, free2: np.ndarray, th: int = TH_LOW,
                                 nn_ratio: float | None = 0.6, check_orientation: bool = False,
                                 k: int = 8) -> np.ndarray:
    """Pairs (K,2) of indices into kp1, kp2 that satisfy x1' F12 x2 = 0 within the ORB-SLAM2 band.

    The ratio test compares the best and second best candidates that pass the geometric tests."""
    F12, _, i1, i2 = _candidates("search_for_triangulation_knn", kp2, F12, epipole_in_2, scale_factors, free1, free2)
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


def epipolar_band_pairs(lines: np.ndarray, p2: np.ndarray, band2: np.ndarray, epipole_in_2: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray]:
    """All pairs (i, j) with point p2[j] within its band of line i: (a x + b y + c)^2 < band2[j] (a^2 + b^2).

    Every epipolar line passes through the epipole e, so a point at distance r from e, at angle t
    around it, lies within b of the line at angle f only if r |sin(t - f)| < b (+ the line's own
    offset from e, rounding). Points are bucketed by that angular half-width (doubling widths), each
    bucket sorted by angle; each line then takes the points of a bucket in its angular window by
    binary search (circular, angles modulo pi), and the exact test above keeps those in the band.
    The result is the pair set of the dense n1 x n2 test (in no particular order)."""
    n1, n2 = len(lines), len(p2)
    empty = np.zeros(0, np.int64)
    if n1 == 0 or n2 == 0:
        return empty, empty
    e = np.asarray(epipole_in_2, np.float64).reshape(2)
    den = lines[:, 0] ** 2 + lines[:, 1] ** 2
    valid = den > 0
    norm = np.sqrt(np.where(valid, den, 1.0))
    offset = np.abs(lines[:, 0] * e[0] + lines[:, 1] * e[1] + lines[:, 2]) / norm  # ~0: lines meet at e
    slack = float(offset[valid].max()) if valid.any() else 0.0
    slack = slack * (1 + 1e-9) + 1e-9 * (1.0 + float(np.abs(e).max()))  # rounding of the bound
    f = np.mod(np.arctan2(-lines[:, 0], lines[:, 1]), np.pi)  # line direction (b, -a) ... angle mod pi
    d = p2 - e
    r = np.hypot(d[:, 0], d[:, 1])
    t = np.mod(np.arctan2(d[:, 1], d[:, 0]), np.pi)
    ratio = (np.sqrt(band2) + slack) / np.maximum(r, 1e-300)
    w = np.where(ratio >= 1.0, np.pi / 2, np.arcsin(np.minimum(ratio, 1.0)))
    w = w * (1 + 1e-9) + 1e-12  # rounding of the angles
    # buckets of half-width up to pi/2 / sqrt(2)^k: a window takes at most ~1.4 times the points it needs
    level = np.clip(np.floor(-2 * np.log2(np.maximum(w, 1e-300) / (np.pi / 2))), 0, 60).astype(np.int64)
    qi_all, pj_all = [], []
    lines_ok = np.flatnonzero(valid)
    lines_ok = lines_ok[np.argsort(f[lines_ok], kind="stable")]  # sorted queries: faster binary searches
    fq = f[lines_ok]
    for lv in np.unique(level).tolist():
        members = np.flatnonzero(level == lv)
        half = np.pi / 2 / 2.0 ** (lv / 2)  # >= every member's w
        order = np.argsort(t[members], kind="stable")
        ts = t[members][order]
        m = len(ts)
        ext = np.concatenate([ts - np.pi, ts, ts + np.pi])
        lo = np.searchsorted(ext, fq - half, side="left")
        hi = np.searchsorted(ext, fq + half, side="left")
        hi = np.minimum(hi, lo + m)  # a window never takes a point twice
        cnt = hi - lo
        tot = int(cnt.sum())
        if tot == 0:
            continue
        q = np.repeat(np.arange(len(fq)), cnt)
        start = np.repeat(lo - np.r_[0, np.cumsum(cnt)[:-1]], cnt)
        pos = np.arange(tot) + start
        qi_all.append(lines_ok[q])
        pj_all.append(members[order[pos % m]])
    if not qi_all:
        return empty, empty
    qi = np.concatenate(qi_all)
    pj = np.concatenate(pj_all)
    li = lines[qi]
    num = li[:, 0] * p2[pj, 0] + li[:, 1] * p2[pj, 1] + li[:, 2]
    keep = num * num < band2[pj] * den[qi]
    return qi[keep], pj[keep]


def same_node_pairs(node1: np.ndarray, node2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """All pairs (i, j) with node1[i] == node2[j] >= 0 (keypoints under one vocabulary node)."""
    node1, node2 = np.asarray(node1, np.int64), np.asarray(node2, np.int64)
    order = np.argsort(node2, kind="stable")
    s = node2[order]
    lo = np.searchsorted(s, node1, side="left")
    hi = np.searchsorted(s, node1, side="right")
    cnt = np.where(node1 >= 0, hi - lo, 0)
    tot = int(cnt.sum())
    if tot == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    q = np.repeat(np.arange(len(node1)), cnt)
    pos = np.arange(tot) + np.repeat(lo - np.r_[0, np.cumsum(cnt)[:-1]], cnt)
    return q, order[pos]


def search_for_triangulation(kp1, kp2, F12: np.ndarray, epipole_in_2: np.ndarray, level_sigma2: np.ndarray,
                             scale_factors: np.ndarray, free1: np.ndarray, free2: np.ndarray, th: int = TH_LOW,
                             nn_ratio: float | None = 0.6, check_orientation: bool = False,
                             nodes1: np.ndarray | None = None, nodes2: np.ndarray | None = None) -> np.ndarray:
    """Pairs (K,2) of indices into kp1, kp2 that satisfy x1' F12 x2 = 0 within the ORB-SLAM2 band.

    Candidates: with nodes1 / nodes2 (each keypoint's vocabulary node of the direct index, -1 for
    none) only keypoints under the same node, as ORB-SLAM2's SearchForTriangulation, then the band
    test; without them every keypoint in the band (epipolar_band_pairs, no dense pass). One Hamming
    distance per candidate. For each free keypoint of kp1 the nearest candidate among the free
    keypoints of kp2 away from the epipole (as ORB-SLAM2) within th; nn_ratio: also below nn_ratio
    times the second nearest candidate (ORB-SLAM2: None); each kp2 keypoint kept for its nearest
    kp1 keypoint."""
    F12, e, i1, i2 = _candidates("search_for_triangulation", kp2, F12, epipole_in_2, scale_factors, free1, free2)
    empty = np.zeros((0, 2), np.int64)
    if len(i1) == 0 or len(i2) == 0:
        return empty
    lines = np.column_stack([kp1.points[i1], np.ones(len(i1))]) @ F12  # (a, b, c) of the line in image 2
    band2 = CHI2_EPIPOLAR * np.asarray(level_sigma2, np.float64)[kp2.octave[i2]]
    if nodes1 is None or nodes2 is None:
        q, c = epipolar_band_pairs(lines, kp2.points[i2], band2, e)
    else:
        q, c = same_node_pairs(np.asarray(nodes1)[i1], np.asarray(nodes2)[i2])
        lq, pc = lines[q], kp2.points[i2[c]]
        num = lq[:, 0] * pc[:, 0] + lq[:, 1] * pc[:, 1] + lq[:, 2]
        keep = num * num < band2[c] * (lq[:, 0] ** 2 + lq[:, 1] ** 2)
        q, c = q[keep], c[keep]
    if len(q) == 0:
        return empty
    dist = hamming_rows(kp1.desc, i1[q], kp2.desc, i2[c])
    best_k, best_d, _, second_d = best_two(q, c, dist, len(i1))
    good = (best_k >= 0) & (best_d <= th)
    if nn_ratio is not None:
        good &= best_d < nn_ratio * second_d
    match = np.where(good, best_k, -1)
    match = unique_targets(match, np.where(good, best_d, 0))
    if check_orientation:
        match = _drop_inconsistent_rotation(match, kp1.angle[i1], kp2.angle[i2])
    sel = np.flatnonzero(match >= 0)
    return np.column_stack([i1[sel], i2[match[sel]]]).astype(np.int64) if len(sel) else empty
