"""Similarity between two 3D point sets: Horn's closed form and ORB-SLAM2's Sim3Solver RANSAC.

Used by loop closing: P1 are map points in keyframe-1 camera coordinates, P2 the matched ones in
keyframe-2 coordinates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hetslam.errors import DegenerateGeometryError


def sim3_horn(P1, P2, fix_scale: bool = False) -> tuple[float, np.ndarray, np.ndarray]:
    """(s, R, t) minimising sum |P2 - (s R P1 + t)|^2 for P1, P2 (N,3), N >= 3.

    Rotation by Horn's unit-quaternion method (JOSA A 4(4), 1987): the eigenvector of the largest
    eigenvalue of the 4x4 matrix N built from M = sum r1 r2^T of centred points. The scale is the
    least-squares one given R, s = sum r2.(R r1) / sum |r1|^2, as ORB-SLAM2 Sim3Solver::ComputeSim3.
    """
    P1 = np.asarray(P1, dtype=np.float64)
    P2 = np.asarray(P2, dtype=np.float64)
    if P1.ndim != 2 or P1.shape[1] != 3 or P1.shape != P2.shape:
        raise DegenerateGeometryError(f"sim3_horn needs P1, P2 of equal shape (N,3), got {P1.shape} and {P2.shape}")
    if len(P1) < 3:
        raise DegenerateGeometryError(f"sim3_horn needs at least 3 point pairs, got {len(P1)}")
    c1, c2 = P1.mean(axis=0), P2.mean(axis=0)
    r1, r2 = P1 - c1, P2 - c2
    spread = np.linalg.svd(r1, compute_uv=False)
    if spread[1] < 1e-9 * max(spread[0], 1e-300):
        raise DegenerateGeometryError("sim3_horn: the points of P1 are coincident or collinear; rotation undetermined")
    M = r1.T @ r2
    Sxx, Sxy, Sxz = M[0]
    Syx, Syy, Syz = M[1]
    Szx, Szy, Szz = M[2]
    N = np.array([
        [Sxx + Syy + Szz, Syz - Szy, Szx - Sxz, Sxy - Syx],
        [Syz - Szy, Sxx - Syy - Szz, Sxy + Syx, Szx + Sxz],
        [Szx - Sxz, Sxy + Syx, -Sxx + Syy - Szz, Syz + Szy],
        [Sxy - Syx, Szx + Sxz, Syz + Szy, -Sxx - Syy + Szz],
    ])
    _, vecs = np.linalg.eigh(N)
    w, x, y, z = vecs[:, -1]
    R = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])
    if fix_scale:
        s = 1.0
    else:
        s = float(np.sum(r2 * (r1 @ R.T)) / np.sum(r1 * r1))
    t = c2 - s * R @ c1
    return s, R, t


@dataclass(frozen=True)
class Sim3Ransac:
    """Result of sim3_ransac: P2 ~= s R P1 + t on the inliers."""

    s: float
    R: np.ndarray
    t: np.ndarray
    inliers: np.ndarray  # (N,) bool
    n_inliers: int
    iterations: int


def _project(K, P):
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.stack([K[0, 0] * P[:, 0] / P[:, 2] + K[0, 2], K[1, 1] * P[:, 1] / P[:, 2] + K[1, 2]], axis=1)


def _inliers(s, R, t, P1, P2, uv1, uv2, K1, K2, max_err1, max_err2):
    """ORB-SLAM2 Sim3Solver::CheckInliers: project P2 into image 1 by S12 and P1 into image 2 by S21."""
    P2_in_1 = (P2 - t) @ R / s  # S12 = S21^-1
    P1_in_2 = s * P1 @ R.T + t
    with np.errstate(invalid="ignore"):
        e1 = np.sum((_project(K1, P2_in_1) - uv1) ** 2, axis=1)
        e2 = np.sum((_project(K2, P1_in_2) - uv2) ** 2, axis=1)
        return (e1 < max_err1) & (e2 < max_err2) & (P2_in_1[:, 2] > 0) & (P1_in_2[:, 2] > 0)


def sim3_ransac(P1, P2, uv1, uv2, K1, K2, sigma2_1=None, sigma2_2=None, fix_scale: bool = False,
                iterations: int = 300, min_inliers: int = 20, probability: float = 0.99, seed: int = 0
                ) -> Sim3Ransac | None:
    """RANSAC over 3-point Horn solutions, as ORB-SLAM2 Sim3Solver (iterate, CheckInliers, refit).

    P1 (N,3), P2 (N,3): matched points in camera-1 / camera-2 coordinates; uv1, uv2 (N,2) their
    keypoints; sigma2_* (N,) the keypoints' level sigma^2 (default 1). A pair is an inlier when both
    reprojection errors are below 9.210 sigma^2 (chi2, 2 dof, 99%). The winning model is refit on its
    inliers. Returns None when no model reaches min_inliers.
    """
    P1 = np.asarray(P1, dtype=np.float64)
    P2 = np.asarray(P2, dtype=np.float64)
    uv1 = np.asarray(uv1, dtype=np.float64)
    uv2 = np.asarray(uv2, dtype=np.float64)
    n = len(P1)
    if P1.shape != (n, 3) or P2.shape != (n, 3) or uv1.shape != (n, 2) or uv2.shape != (n, 2):
        raise DegenerateGeometryError(
            f"sim3_ransac needs P1, P2 (N,3) and uv1, uv2 (N,2); got {P1.shape} {P2.shape} {uv1.shape} {uv2.shape}")
    if n < 3:
        raise DegenerateGeometryError(f"sim3_ransac needs at least 3 matches, got {n}")
    K1 = np.asarray(K1, dtype=np.float64)
    K2 = np.asarray(K2, dtype=np.float64)
    s1 = np.ones(n) if sigma2_1 is None else np.asarray(sigma2_1, dtype=np.float64)
    s2 = np.ones(n) if sigma2_2 is None else np.asarray(sigma2_2, dtype=np.float64)
    max_err1, max_err2 = 9.210 * s1, 9.210 * s2
    rng = np.random.default_rng(seed)

    # Adaptive iteration count as ORB-SLAM2 Sim3Solver::SetRansacParameters (epsilon = min_inliers / N).
    eps = min(min_inliers, n) / n
    max_it = iterations if eps >= 1.0 else int(np.ceil(np.log(1 - probability) / np.log(1 - eps ** 3)))
    max_it = max(1, min(max_it, iterations))

    best = None
    for it in range(max_it):
        sample = rng.choice(n, size=3, replace=False)
        try:
            s, R, t = sim3_horn(P1[sample], P2[sample], fix_scale)
        except DegenerateGeometryError:
            continue
        if not (np.isfinite(s) and s > 0):
            continue
        inl = _inliers(s, R, t, P1, P2, uv1, uv2, K1, K2, max_err1, max_err2)
        if best is None or inl.sum() > best[1].sum():
            best = ((s, R, t), inl, it + 1)
    if best is None or best[1].sum() < max(min_inliers, 3):
        return None
    inl = best[1]
    try:
        s, R, t = sim3_horn(P1[inl], P2[inl], fix_scale)
        refit = _inliers(s, R, t, P1, P2, uv1, uv2, K1, K2, max_err1, max_err2)
        if refit.sum() < inl.sum():
            (s, R, t), refit = best[0], inl
    except DegenerateGeometryError:
        (s, R, t), refit = best[0], inl
    return Sim3Ransac(s, R, t, refit, int(refit.sum()), best[2])
