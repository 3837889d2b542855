"""Descriptor matchers modelled on ORB-SLAM2's ORBmatcher. Every matcher is a pure function over
keypoint arrays and returns index arrays (-1: no match). Each target keypoint ends up matched to at
most one query: the nearest in descriptor distance (ORB-SLAM2 reaches the same with order-dependent
loops; here the result does not depend on the query order)."""

from __future__ import annotations

import cv2
import numpy as np

from hetslam.features.errors import FeatureError
from hetslam.features.grid import FeatureGrid
from hetslam.features.distance import _as_desc, hamming_rows
from hetslam.features.keypoints import Keypoints
from hetslam.features.rotation import rotation_consistent
from hetslam.features.selection import NO_DIST, best_two, unique_targets

TH_HIGH = 100
TH_LOW = 50


def _drop_inconsistent_rotation(match: np.ndarray, angle_q: np.ndarray, angle_t: np.ndarray) -> np.ndarray:
    qi = np.flatnonzero(match >= 0)
    if len(qi):
        keep = rotation_consistent(angle_q[qi] - angle_t[match[qi]])
        match = match.copy()
        match[qi[~keep]] = -1
    return match


def search_for_initialization(kp1: Keypoints, kp2: Keypoints, prev_matched_uv: np.ndarray, window: float = 100.0,
                              nn_ratio: float = 0.9, check_orientation: bool = True,
                              grid2: FeatureGrid | None = None) -> np.ndarray:
    """ORB-SLAM2 ORBmatcher::SearchForInitialization: every level-0 keypoint of frame 1 looks for
    level-0 keypoints of frame 2 within a square window around prev_matched_uv (its position in the
    previous attempt, at first its own position); best distance <= TH_LOW and < nn_ratio * second best.

    Returns matches12 (N1,) index into kp2 or -1. The caller updates prev_matched_uv from it
    (prev[m >= 0] = kp2.points[m[m >= 0]]), as ORB-SLAM2 does in place."""
    prev = np.asarray(prev_matched_uv, np.float64)
    if prev.shape != (len(kp1), 2):
        raise FeatureError(f"search_for_initialization: prev_matched_uv must be ({len(kp1)},2), got {prev.shape}")
    grid2 = grid2 or FeatureGrid(kp2.points, kp2.octave)
    i1 = np.flatnonzero(kp1.octave == 0)
    q, k = grid2.in_areas(prev[i1, 0], prev[i1, 1], window, 0, 0)
    d = hamming_rows(kp1.desc, i1[q], kp2.desc, k)
    best_k, best_d, _, second_d = best_two(q, k, d, len(i1))
    ok = (best_k >= 0) & (best_d <= TH_LOW) & (best_d < nn_ratio * second_d)
    m = unique_targets(np.where(ok, best_k, -1), best_d)
    if check_orientation:
        m = _drop_inconsistent_rotation(m, kp1.angle[i1], kp2.angle)
    matches12 = np.full(len(kp1), -1, np.int64)
    matches12[i1] = m
    return matches12


def search_by_projection(proj_uv: np.ndarray, radius, min_level, max_level, query_desc: np.ndarray, kp: Keypoints,
                         target_taken: np.ndarray | None = None, th: int = TH_HIGH, nn_ratio: float | None = None,
                         query_angle: np.ndarray | None = None, grid: FeatureGrid | None = None,
                         max_chi2: float | None = None, inv_level_sigma2: np.ndarray | None = None):
    """ORB-SLAM2 ORBmatcher::SearchByProjection / Fuse for M projected points.

    proj_uv (M,2) undistorted pixels; radius, min_level, max_level scalars or (M,) (level limits as
    GetFeaturesInArea: -1 = none); query_desc (M,32); kp the target keypoints; target_taken (N,) bool
    keypoints to skip. A match needs best distance <= th; with nn_ratio, a best and second best on the
    same level must also satisfy best <= nn_ratio * second (ORB-SLAM2's local-map rule); with
    query_angle (M,), the rotation histogram filter. With max_chi2 and inv_level_sigma2, candidates
    whose squared pixel error times inv_level_sigma2[octave] exceeds max_chi2 are skipped (Fuse: 5.99).

    Returns (match_idx (M,) into kp or -1, dist (M,) int, -1 where unmatched)."""
    proj_uv = np.asarray(proj_uv, np.float64).reshape(-1, 2)
    m_q = len(proj_uv)
    query_desc = _as_desc(query_desc, "search_by_projection: query_desc")
    if len(query_desc) != m_q:
        raise FeatureError(f"search_by_projection: query_desc has {len(query_desc)} rows for {m_q} points")
    grid = grid or FeatureGrid(kp.points, kp.octave)
    q, k = grid.in_areas(proj_uv[:, 0], proj_uv[:, 1], radius, min_level, max_level)
    if target_taken is not None:
        target_taken = np.asarray(target_taken, bool)
        if target_taken.shape != (len(kp),):
            raise FeatureError(f"search_by_projection: target_taken must be ({len(kp)},), got {target_taken.shape}")
        free = ~target_taken[k]
        q, k = q[free], k[free]
    if max_chi2 is not None:
        if inv_level_sigma2 is None:
            raise FeatureError("search_by_projection: max_chi2 needs inv_level_sigma2")
        e2 = ((kp.points[k] - proj_uv[q]) ** 2).sum(1)
        near = e2 * np.asarray(inv_level_sigma2)[kp.octave[k]] <= max_chi2
        q, k = q[near], k[near]
    d = hamming_rows(query_desc, q, kp.desc, k)
    best_k, best_d, second_k, second_d = best_two(q, k, d, m_q)
    ok = (best_k >= 0) & (best_d <= th)
    if nn_ratio is not None:
        same_level = (second_k >= 0) & (kp.octave[np.maximum(second_k, 0)] == kp.octave[np.maximum(best_k, 0)])
        ok &= ~(same_level & (best_d > nn_ratio * second_d))
    match = unique_targets(np.where(ok, best_k, -1), best_d)
    if query_angle is not None:
        query_angle = np.asarray(query_angle, np.float64)
        if query_angle.shape != (m_q,):
            raise FeatureError(f"search_by_projection: query_angle must be ({m_q},), got {query_angle.shape}")
        match = _drop_inconsistent_rotation(match, query_angle, kp.angle)
    dist = np.where(match >= 0, best_d, -1)
    return match, dist


def match_by_descriptors(desc_a: np.ndarray, desc_b: np.ndarray, th: int = TH_LOW, nn_ratio: float = 0.7,
                         angle_a: np.ndarray | None = None, angle_b: np.ndarray | None = None):
    """Brute-force stand-in for ORB-SLAM2's SearchByBoW: nearest neighbour of every a in b, kept if
    distance <= th and < nn_ratio * second nearest, each b used once (nearest a), and with both
    angle arrays the rotation histogram filter. Returns (idx_ab (Na,) or -1, dist (Na,) or -1).
    Costs Na*Nb distances (about 20 ns each here): restrict the inputs where possible."""
    desc_a = _as_desc(desc_a, "match_by_descriptors: desc_a")
    desc_b = _as_desc(desc_b, "match_by_descriptors: desc_b")
    na, nb = len(desc_a), len(desc_b)
    if na == 0 or nb == 0:
        return np.full(na, -1, np.int64), np.full(na, -1, np.int64)
    dist, nidx = cv2.batchDistance(desc_a, desc_b, cv2.CV_32S, normType=cv2.NORM_HAMMING, K=min(2, nb))
    best_k = nidx[:, 0].astype(np.int64)
    best_d = dist[:, 0].astype(np.int64)
    second_d = dist[:, 1].astype(np.int64) if nb > 1 else np.full(na, NO_DIST, np.int64)
    ok = (best_d <= th) & (best_d < nn_ratio * second_d)
    match = unique_targets(np.where(ok, best_k, -1), best_d)
    if angle_a is not None and angle_b is not None:
        match = _drop_inconsistent_rotation(match, np.asarray(angle_a, np.float64), np.asarray(angle_b, np.float64))
    return match, np.where(match >= 0, best_d, -1)
