"""Two-view motion and structure from F or H, with ORB-SLAM2's acceptance rules.

check_rt, reconstruct_f and reconstruct_h follow ORB-SLAM2 Initializer::CheckRT / ReconstructF /
ReconstructH (Mur-Artal et al., TRO 2015, sec. IV-D). They never raise on a scene that merely fails
the rules: they return ok=False with a human-readable reason (the tracker reports it to users).
Malformed input (wrong shapes) raises DegenerateGeometryError.

ORB-SLAM2 runs CheckRT once per motion hypothesis, one SVD per match; here check_motions scores all
of them (8 for H, 4 for F) in one batch: every motion x match DLT is solved together
(triangulate_many) and the checks run on (motions, matches) arrays, with the same decisions
(benchmarks/compare_initialization.py checks them against the per-hypothesis code).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hetslam.errors import DegenerateGeometryError
from hetslam.geometry.epipolar import decompose_essential, essential_from_fundamental
from hetslam.geometry.triangulation import triangulate_many

# cos(parallax) at or above this (parallax below ~0.36 deg) counts as "no parallax" in ORB-SLAM2.
COS_PARALLAX_MAX = 0.99998
# ORB-SLAM2 measures the parallax of a hypothesis at the 50th-smallest cosine (robust to a few outliers).
PARALLAX_RANK = 50


@dataclass(frozen=True)
class Reconstruction:
    """Outcome of reconstruct_f / reconstruct_h. R21, t21 (|t21| = 1) take frame-1 points to frame 2.

    On failure ok is False, reason says why, and R21/t21/points hold the best hypothesis found (or None
    when none could be formed) so that callers can still inspect it.
    """

    ok: bool
    reason: str
    R21: np.ndarray | None
    t21: np.ndarray | None
    points: np.ndarray            # (N,3) frame-1 coordinates, NaN where not triangulated
    triangulated: np.ndarray      # (N,) bool
    parallax_deg: float
    n_good: int
    hypotheses: list = field(default_factory=list)  # [(n_good, parallax_deg)] per motion hypothesis


def _check_matches(x1, x2, inliers):
    x1 = np.asarray(x1, dtype=np.float64)
    x2 = np.asarray(x2, dtype=np.float64)
    if x1.ndim != 2 or x1.shape[1] != 2 or x1.shape != x2.shape:
        raise DegenerateGeometryError(f"x1 and x2 must have equal shape (N,2), got {x1.shape} and {x2.shape}")
    inliers = np.asarray(inliers)
    if inliers.shape != (len(x1),) or inliers.dtype != bool:
        raise DegenerateGeometryError(
            f"inliers must be a bool mask of shape ({len(x1)},), got {inliers.dtype} {inliers.shape}")
    return x1, x2, inliers


def _check_K(K):
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise DegenerateGeometryError(f"K must be a 3x3 camera matrix with positive focal lengths, got {K!r}")
    return K


@dataclass(frozen=True)
class MotionScores:
    """check_motions' verdict on h motion hypotheses over the n inlier matches (idx into the N matches)."""

    idx: np.ndarray               # (n,) indices of the inlier matches
    X: np.ndarray                 # (h,n,3) DLT points in frame 1 (zeros where not finite)
    counted: np.ndarray           # (h,n) bool: finite, in front of both cameras, reprojects within th2
    far: np.ndarray               # (h,n) bool: parallax too small to measure (cos >= COS_PARALLAX_MAX)
    n_good: np.ndarray            # (h,) int: counted.sum(1)
    parallax_deg: np.ndarray      # (h,) float

    def outcome(self, k: int, n: int):
        """Hypothesis k as check_rt returns it: (n_good, points (n,3) NaN where not counted, good, parallax)."""
        points = np.full((n, 3), np.nan)
        good = np.zeros(n, dtype=bool)
        c = self.counted[k]
        points[self.idx[c]] = self.X[k][c]
        good[self.idx[c & ~self.far[k]]] = True
        return int(self.n_good[k]), points, good, float(self.parallax_deg[k])


def check_motions(Rs, ts, x1, x2, inliers, K, th2: float = 4.0) -> MotionScores:
    """ORB-SLAM2 Initializer::CheckRT for h motion hypotheses (Rs (h,3,3), ts (h,3)) at once.

    A match counts ("n_good") when its DLT point is finite, lies in front of both cameras (unless the
    rays are nearly parallel), and reprojects within th2 (squared pixels, ORB-SLAM2 uses 4 sigma^2)
    in both images. Of those, good is set only where the parallax is measurable (cos < 0.99998).
    parallax_deg is taken at the min(50, n-1)-th smallest cosine over counted matches. All h x n
    points are triangulated in one batch (triangulate_many) and checked as (h,n) arrays.
    """
    x1, x2, inliers = _check_matches(x1, x2, inliers)
    K = _check_K(K)
    Rs = np.asarray(Rs, dtype=np.float64)
    ts = np.asarray(ts, dtype=np.float64)
    if Rs.ndim != 3 or Rs.shape[1:] != (3, 3) or ts.shape != (len(Rs), 3):
        raise DegenerateGeometryError(f"check_motions needs Rs (h,3,3) and ts (h,3), got {Rs.shape} and {ts.shape}")
    h = len(Rs)
    idx = np.flatnonzero(inliers)
    n = len(idx)
    if n == 0 or h == 0:
        z = np.zeros((h, n), dtype=bool)
        return MotionScores(idx, np.zeros((h, n, 3)), z, z, np.zeros(h, dtype=np.int64), np.zeros(h))
    P1 = K @ np.hstack([np.eye(3), np.zeros((3, 1))])
    # one K @ [R|t] per hypothesis, as check_rt always formed them (bitwise the same P2, hence A)
    P2s = np.stack([K @ np.hstack([R, t[:, None]]) for R, t in zip(Rs, ts)])
    O2 = -np.einsum("hji,hj->hi", Rs, ts)[:, None, :]  # second optical centres in frame 1, (h,1,3)
    a, b = x1[idx], x2[idx]
    X = triangulate_many(P1, P2s, a, b)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        finite = np.all(np.isfinite(X), axis=2)
        X = np.where(finite[..., None], X, 0.0)
        n2 = X - O2
        cos_par = np.sum(X * n2, axis=2) / (np.linalg.norm(X, axis=2) * np.linalg.norm(n2, axis=2))
        far = cos_par >= COS_PARALLAX_MAX  # ORB-SLAM2 waives the depth test for (almost) parallel rays
        X2 = np.matmul(X, Rs.transpose(0, 2, 1)) + ts[:, None, :]
        in_front = ((X[..., 2] > 0) | far) & ((X2[..., 2] > 0) | far)
        fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
        e1 = (fx * X[..., 0] / X[..., 2] + cx - a[:, 0]) ** 2 + (fy * X[..., 1] / X[..., 2] + cy - a[:, 1]) ** 2
        e2 = (fx * X2[..., 0] / X2[..., 2] + cx - b[:, 0]) ** 2 + (fy * X2[..., 1] / X2[..., 2] + cy - b[:, 1]) ** 2
        counted = finite & np.isfinite(cos_par) & in_front & (e1 <= th2) & (e2 <= th2)
    n_good = counted.sum(axis=1)
    parallax = np.zeros(h)
    for k in np.flatnonzero(n_good):
        c = cos_par[k][counted[k]]
        rank = min(PARALLAX_RANK, len(c) - 1)
        parallax[k] = np.degrees(np.arccos(np.clip(np.partition(c, rank)[rank], -1.0, 1.0)))
    return MotionScores(idx, X, counted, far, n_good, parallax)


def check_rt(R, t, x1, x2, inliers, K, th2: float = 4.0):
    """Score one motion hypothesis (R, t) on the inlier matches, as ORB-SLAM2 Initializer::CheckRT
    (check_motions with h = 1; see there for the rules).

    Returns (n_good, points (N,3) in frame 1 with NaN where not counted, good (N,) bool, parallax_deg).
    """
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    if R.shape != (3, 3) or t.shape != (3,):
        raise DegenerateGeometryError(f"check_rt needs R (3,3) and t (3,), got {R.shape} and {t.shape}")
    scores = check_motions(R[None], t[None], x1, x2, inliers, K, th2)
    return scores.outcome(0, len(np.asarray(x1)))


def reconstruct_f(F21, inliers, x1, x2, K, sigma: float = 1.0, min_parallax: float = 1.0,
                  min_triangulated: int = 50) -> Reconstruction:
    """Motion from F21 as ORB-SLAM2 Initializer::ReconstructF.

    E21 = K^T F21 K is decomposed into four motions; the winner must triangulate at least
    max(0.9 N_inliers, min_triangulated) points, be the only hypothesis above 0.7 x the best count
    ("clearly best"), and have parallax above min_parallax degrees.
    """
    x1, x2, inliers = _check_matches(x1, x2, inliers)
    K = _check_K(K)
    n_inl = int(inliers.sum())
    R1, R2, t = decompose_essential(essential_from_fundamental(F21, K))
    motions = [(R1, t), (R2, t), (R1, -t), (R2, -t)]
    th2 = 4.0 * sigma * sigma
    scores = check_motions(np.stack([m[0] for m in motions]), np.stack([m[1] for m in motions]), x1, x2,
                           inliers, K, th2)
    counts = [int(c) for c in scores.n_good]
    max_good = max(counts)
    best = int(np.argmax(counts))
    min_good = max(int(0.9 * n_inl), min_triangulated)
    n_similar = sum(c > 0.7 * max_good for c in counts)
    n_good, points, good, parallax = scores.outcome(best, len(x1))
    hyps = [(c, float(p)) for c, p in zip(counts, scores.parallax_deg)]

    reasons = []
    if max_good < min_good:
        reasons.append(f"too few points triangulated from F ({max_good} < {min_good} = max(0.9 x {n_inl} "
                       f"inliers, {min_triangulated}))")
    if n_similar > 1:
        reasons.append(f"no clearly best F hypothesis ({n_similar} of 4 motions triangulate more than "
                       f"0.7 x {max_good} points)")
    if not parallax > min_parallax:
        reasons.append(f"low parallax ({parallax:.2f} deg < {min_parallax})")
    R_best, t_best = motions[best]
    return Reconstruction(not reasons, "; ".join(reasons), R_best, t_best, points, good, parallax, n_good, hyps)


def homography_motions(H21, K):
    """Faugeras-Lustman decomposition of H21 into 8 (R, t, n) hypotheses, as ORB-SLAM2 ReconstructH.

    Returns a list of (R21, t21 with |t| = 1, plane normal n in frame 1). Raises DegenerateGeometryError
    when singular values of K^-1 H K repeat (no unique decomposition).
    """
    H21 = np.asarray(H21, dtype=np.float64)
    if H21.shape != (3, 3) or not np.all(np.isfinite(H21)):
        raise DegenerateGeometryError(f"H21 must be a finite 3x3 matrix, got shape {H21.shape}")
    K = _check_K(K)
    A = np.linalg.inv(K) @ H21 @ K
    U, w, Vt = np.linalg.svd(A)
    V = Vt.T
    s = np.linalg.det(U) * np.linalg.det(Vt)
    d1, d2, d3 = w
    if d2 <= 0 or d3 <= 0 or d1 / d2 < 1.00001 or d2 / d3 < 1.00001:
        raise DegenerateGeometryError(
            f"homography singular values {d1:.6g}, {d2:.6g}, {d3:.6g} repeat or vanish: no unique motion")
    aux1 = np.sqrt((d1 * d1 - d2 * d2) / (d1 * d1 - d3 * d3))
    aux3 = np.sqrt((d2 * d2 - d3 * d3) / (d1 * d1 - d3 * d3))
    x1 = [aux1, aux1, -aux1, -aux1]
    x3 = [aux3, -aux3, aux3, -aux3]
    motions = []

    def _normal(i):
        nrm = V @ np.array([x1[i], 0.0, x3[i]])
        return -nrm if nrm[2] < 0 else nrm

    # case d' = d2
    aux_st = np.sqrt((d1 * d1 - d2 * d2) * (d2 * d2 - d3 * d3)) / ((d1 + d3) * d2)
    ct = (d2 * d2 + d1 * d3) / ((d1 + d3) * d2)
    st = [aux_st, -aux_st, -aux_st, aux_st]
    for i in range(4):
        Rp = np.array([[ct, 0.0, -st[i]], [0.0, 1.0, 0.0], [st[i], 0.0, ct]])
        tt = U @ (np.array([x1[i], 0.0, -x3[i]]) * (d1 - d3))
        motions.append((s * U @ Rp @ Vt, tt / np.linalg.norm(tt), _normal(i)))
    # case d' = -d2
    aux_sp = np.sqrt((d1 * d1 - d2 * d2) * (d2 * d2 - d3 * d3)) / ((d1 - d3) * d2)
    cp = (d1 * d3 - d2 * d2) / ((d1 - d3) * d2)
    sp = [aux_sp, -aux_sp, -aux_sp, aux_sp]
    for i in range(4):
        Rp = np.array([[cp, 0.0, sp[i]], [0.0, -1.0, 0.0], [sp[i], 0.0, -cp]])
        tt = U @ (np.array([x1[i], 0.0, x3[i]]) * (d1 + d3))
        motions.append((s * U @ Rp @ Vt, tt / np.linalg.norm(tt), _normal(i)))
    return motions


def reconstruct_h(H21, inliers, x1, x2, K, sigma: float = 1.0, min_parallax: float = 1.0,
                  min_triangulated: int = 50) -> Reconstruction:
    """Motion from H21 as ORB-SLAM2 Initializer::ReconstructH.

    Of the 8 hypotheses the best must beat the second best clearly (second < 0.75 x best), have
    parallax >= min_parallax degrees, and triangulate more than min_triangulated and more than
    0.9 N_inliers points.
    """
    x1, x2, inliers = _check_matches(x1, x2, inliers)
    n = len(x1)
    n_inl = int(inliers.sum())
    try:
        motions = homography_motions(H21, K)
    except DegenerateGeometryError as exc:
        return Reconstruction(False, f"homography cannot be decomposed ({exc})", None, None,
                              np.full((n, 3), np.nan), np.zeros(n, bool), 0.0, 0)
    th2 = 4.0 * sigma * sigma
    scores = check_motions(np.stack([m[0] for m in motions]), np.stack([m[1] for m in motions]), x1, x2,
                           inliers, K, th2)
    counts = [int(c) for c in scores.n_good]
    best_good, second_good, best = 0, 0, -1
    for i, c in enumerate(counts):  # ORB-SLAM2's running best / second best (ties keep the first)
        if c > best_good:
            second_good, best_good, best = best_good, c, i
        elif c > second_good:
            second_good = c
    hyps = [(c, float(p)) for c, p in zip(counts, scores.parallax_deg)]
    if best < 0:
        return Reconstruction(False, "no H hypothesis triangulates any point", None, None,
                              np.full((n, 3), np.nan), np.zeros(n, bool), 0.0, 0, hyps)
    n_good, points, good, parallax = scores.outcome(best, n)
    reasons = []
    if not second_good < 0.75 * best_good:
        reasons.append(f"no clearly best H hypothesis (second best {second_good} >= 0.75 x best {best_good} "
                       "points)")
    if not best_good > min_triangulated or not best_good > 0.9 * n_inl:
        reasons.append(f"too few points triangulated from H ({best_good}; need > {min_triangulated} and "
                       f"> 0.9 x {n_inl} inliers)")
    if not parallax >= min_parallax:
        reasons.append(f"low parallax ({parallax:.2f} deg < {min_parallax})")
    R_best, t_best, _ = motions[best]
    return Reconstruction(not reasons, "; ".join(reasons), R_best, t_best, points, good, parallax, n_good, hyps)
