"""Sim(3) refinement on matched map points (ORB-SLAM2 Optimizer::OptimizeSim3).

Starts from a Sim(3) of hetslam.geometry.sim3_ransac (P2 ~ s R P1 + t) and minimises both
reprojection errors of every match: P2 mapped by S12 = S21^-1 into image 1 against its keypoint
uv1, and P1 mapped by S21 into image 2 against uv2, each weighted by the keypoint's 1/sigma^2 with
a Huber kernel of delta sqrt(th2) on the 2-D error of each edge. ORB-SLAM2 runs 5 LM iterations,
drops matches with either chi2 above th2, refines again (10 iterations when it dropped some, else 5)
and counts the matches whose both errors are within th2; with fewer than 10 matches left it gives
up. Here the Huber kernel on an edge's 2-D error is applied by iteratively reweighted least squares
around scipy's Levenberg-Marquardt (scipy's own robust losses act on single residuals, not edges).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from hetslam.errors import DegenerateGeometryError
from hetslam.geometry.poses import so3_exp

SIM3_CHI2 = 10.0      # th2 of LoopClosing::ComputeSim3's OptimizeSim3(..., 10, fixScale)
MIN_REMAINING = 10    # OptimizeSim3 returns 0 inliers when fewer than 10 matches survive
_IRLS_ROUNDS = 3


@dataclass(frozen=True)
class Sim3Refinement:
    """P2 ~= s R P1 + t; inliers (N,) bool: matches whose both chi2 are <= th2 after the refinement."""

    s: float
    R: np.ndarray
    t: np.ndarray
    inliers: np.ndarray
    n_inliers: int
    chi2_1: np.ndarray
    chi2_2: np.ndarray


def _project(K, P):
    z = P[:, 2]
    z = np.where(np.abs(z) < 1e-12, 1e-12, z)
    return np.stack([K[0, 0] * P[:, 0] / z + K[0, 2], K[1, 1] * P[:, 1] / z + K[1, 2]], axis=1)


def sim3_reprojection_chi2(s, R, t, P1, P2, uv1, uv2, K1, K2, inv_sigma2_1, inv_sigma2_2):
    """(chi2_1 (N,), chi2_2 (N,)): squared reprojection errors in image 1 and image 2 times 1/sigma^2."""
    P2_in_1 = (P2 - t) @ R / s
    P1_in_2 = s * P1 @ R.T + t
    e1 = _project(K1, P2_in_1) - uv1
    e2 = _project(K2, P1_in_2) - uv2
    return np.sum(e1 * e1, axis=1) * inv_sigma2_1, np.sum(e2 * e2, axis=1) * inv_sigma2_2


def _unpack(x, s0, R0, t0, fix_scale):
    R = so3_exp(x[:3]) @ R0
    t = t0 + x[3:6]
    s = s0 if fix_scale else s0 * float(np.exp(x[6]))
    return s, R, t


def _solve(s, R, t, P1, P2, uv1, uv2, K1, K2, w1, w2, delta, fix_scale, max_nfev):
    """IRLS: Huber weights per edge from the current errors, then a weighted LM solve; repeated."""
    for _ in range(_IRLS_ROUNDS):
        c1, c2 = sim3_reprojection_chi2(s, R, t, P1, P2, uv1, uv2, K1, K2, w1, w2)
        h1 = np.sqrt(w1 * np.minimum(1.0, delta / np.maximum(np.sqrt(c1), 1e-12)))
        h2 = np.sqrt(w2 * np.minimum(1.0, delta / np.maximum(np.sqrt(c2), 1e-12)))
        s0, R0, t0 = s, R, t

        def residuals(x):
            si, Ri, ti = _unpack(x, s0, R0, t0, fix_scale)
            e1 = (_project(K1, (P2 - ti) @ Ri / si) - uv1) * h1[:, None]
            e2 = (_project(K2, si * P1 @ Ri.T + ti) - uv2) * h2[:, None]
            return np.concatenate([e1.ravel(), e2.ravel()])

        x0 = np.zeros(6 if fix_scale else 7)
        sol = least_squares(residuals, x0, method="lm", max_nfev=max_nfev * (len(x0) + 1))
        s, R, t = _unpack(sol.x, s0, R0, t0, fix_scale)
    return s, R, t


def refine_sim3(s, R, t, P1, P2, uv1, uv2, K1, K2, sigma2_1=None, sigma2_2=None, th2: float = SIM3_CHI2,
                fix_scale: bool = False) -> Sim3Refinement:
    """Refined (s, R, t) with P2 ~ s R P1 + t and the inlier matches (ORB-SLAM2 OptimizeSim3).

    P1, P2 (N,3) matched points in camera-1 / camera-2 coordinates; uv1, uv2 (N,2) their keypoints;
    sigma2_* (N,) the keypoints' level sigma^2 (default 1). With fewer than 10 matches surviving the
    first pass the input transform is returned with no inliers (n_inliers 0), as ORB-SLAM2 does.
    """
    P1 = np.asarray(P1, np.float64)
    P2 = np.asarray(P2, np.float64)
    uv1 = np.asarray(uv1, np.float64)
    uv2 = np.asarray(uv2, np.float64)
    n = len(P1)
    if P1.shape != (n, 3) or P2.shape != (n, 3) or uv1.shape != (n, 2) or uv2.shape != (n, 2):
        raise DegenerateGeometryError(
            f"refine_sim3 needs P1, P2 (N,3) and uv1, uv2 (N,2); got {P1.shape} {P2.shape} {uv1.shape} {uv2.shape}")
    if not (np.isfinite(s) and s > 0):
        raise DegenerateGeometryError(f"refine_sim3: the initial scale must be positive and finite, got {s}")
    R = np.asarray(R, np.float64)
    t = np.asarray(t, np.float64).reshape(3)
    K1 = np.asarray(K1, np.float64)
    K2 = np.asarray(K2, np.float64)
    w1 = 1.0 / (np.ones(n) if sigma2_1 is None else np.asarray(sigma2_1, np.float64))
    w2 = 1.0 / (np.ones(n) if sigma2_2 is None else np.asarray(sigma2_2, np.float64))
    delta = float(np.sqrt(th2))
    none = np.zeros(n, bool)
    if n < MIN_REMAINING:
        c1, c2 = sim3_reprojection_chi2(s, R, t, P1, P2, uv1, uv2, K1, K2, w1, w2)
        return Sim3Refinement(float(s), R, t, none, 0, c1, c2)

    s1, R1, t1 = _solve(s, R, t, P1, P2, uv1, uv2, K1, K2, w1, w2, delta, fix_scale, max_nfev=5)
    c1, c2 = sim3_reprojection_chi2(s1, R1, t1, P1, P2, uv1, uv2, K1, K2, w1, w2)
    keep = (c1 <= th2) & (c2 <= th2)
    if keep.sum() < MIN_REMAINING:
        return Sim3Refinement(float(s), R, t, none, 0, c1, c2)
    more = 10 if (~keep).any() else 5
    s2, R2, t2 = _solve(s1, R1, t1, P1[keep], P2[keep], uv1[keep], uv2[keep], K1, K2, w1[keep], w2[keep],
                        delta, fix_scale, max_nfev=more)
    c1, c2 = sim3_reprojection_chi2(s2, R2, t2, P1, P2, uv1, uv2, K1, K2, w1, w2)
    inliers = keep & (c1 <= th2) & (c2 <= th2)
    return Sim3Refinement(float(s2), R2, t2, inliers, int(inliers.sum()), c1, c2)
