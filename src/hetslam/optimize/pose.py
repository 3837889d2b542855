"""Motion-only bundle adjustment of one frame, as ORB-SLAM2 Optimizer::PoseOptimization, on GTSAM.

The tracker calls this twice per frame with 300-1500 points, so instead of one GTSAM factor per point
(whose Python construction would dominate) all projections of one round live in a single vectorized
gtsam.CustomFactor on the pose: numpy computes the (2M,) residual and (2M,6) Jacobian, GTSAM's
Levenberg-Marquardt does the rest. A round whose inliers and kernel equal the previous round's is not
solved again (same start pose, deterministic solver: it would return the same pose).

GTSAM convention: the variable is the camera pose in the world, T_wc (gtsam.Pose3, as PinholeCamera
uses it), with GTSAM's right perturbation T_wc Exp(xi), xi = (omega, v). The core's T_cw is converted
in and out here.
"""

from __future__ import annotations

import gtsam
import numpy as np

from hetslam.errors import OptimizationError
from hetslam.geometry.poses import invert_pose
from hetslam.optimize.robust import CHI2_MONO, HUBER_DELTA

POSE_KEY = gtsam.symbol("x", 0)
ROUNDS = 4                 # ORB-SLAM2: 4 optimizations ...
ITERATIONS_PER_ROUND = 10  # ... of 10 iterations each
ROBUST_ROUNDS = 3          # the Huber kernel is dropped after the third round's classification
MIN_EDGES_FOR_MORE_ROUNDS = 10
LAMBDA_UPPER_BOUND = 1e12  # above any Hessian diagonal here (GTSAM's default 1e5 is below it: _lm_params)


def _check(T_cw, points_w, uv, inv_sigma2, K, outlier):
    T_cw = np.asarray(T_cw, dtype=np.float64)
    if T_cw.shape != (4, 4):
        raise OptimizationError(f"optimize_pose: T_cw must be 4x4, got {T_cw.shape}")
    P = np.asarray(points_w, dtype=np.float64)
    x = np.asarray(uv, dtype=np.float64)
    w = np.asarray(inv_sigma2, dtype=np.float64).reshape(-1)
    m = len(P)
    if P.shape != (m, 3) or x.shape != (m, 2) or w.shape != (m,):
        raise OptimizationError(
            f"optimize_pose: need points_w (M,3), uv (M,2), inv_sigma2 (M,); got {P.shape}, {x.shape}, {w.shape}")
    if not (np.all(np.isfinite(P)) and np.all(np.isfinite(x)) and np.all(w > 0)):
        raise OptimizationError("optimize_pose: points_w/uv must be finite and inv_sigma2 positive")
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise OptimizationError(f"optimize_pose: K must be 3x3, got {K.shape}")
    if outlier is None:
        out = np.zeros(m, dtype=bool)
    else:
        out = np.asarray(outlier, dtype=bool).reshape(-1).copy()
        if out.shape != (m,):
            raise OptimizationError(f"optimize_pose: outlier mask must have shape ({m},), got {out.shape}")
    return T_cw, P, x, w, K, out


def reprojection_chi2(T_cw, points_w, uv, inv_sigma2, K):
    """Per-point chi2 = inv_sigma2 |proj - uv|^2 and depth (M,), for outlier classification."""
    Pc = points_w @ T_cw[:3, :3].T + T_cw[:3, 3]
    x, y, z = Pc[:, 0], Pc[:, 1], Pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        inv_z = 1.0 / z
        # (proj - uv) per coordinate, and the sum of their squares (what np.sum over the (M,2) axis adds)
        du = (K[0, 0] * x * inv_z + K[0, 2]) - uv[:, 0]
        dv = (K[1, 1] * y * inv_z + K[1, 2]) - uv[:, 1]
        chi2 = inv_sigma2 * (du * du + dv * dv)
    chi2[~np.isfinite(chi2)] = np.inf
    return chi2, z


class _RoundResiduals:
    """The whitened residuals of one LM run's points (fixed for the run: the points, their pixels and
    weights), evaluated at each pose GTSAM asks for. With a few hundred points the callback's cost is
    its numpy call count, not the arithmetic (it runs ~7 times per LM run), so: the per-run constants
    are computed once; GTSAM linearizes at the pose whose error it has just evaluated (the start, and
    every accepted step), so the last pose's projection and Huber terms are kept and the Jacobian call
    only adds the Jacobian; and the Huber rows are transformed in the Jacobian's own (6, 2M) layout.
    Every element is computed by the same float operations in the same order as huber_residuals and
    the written-out pinhole derivative, so the results are bit for bit those of that formulation
    (checked on recorded KITTI calls)."""

    def __init__(self, P, uv, sqrt_w, K, robust: bool) -> None:
        self.P, self.sqrt_w, self.robust = P, sqrt_w, robust
        self.m = len(P)
        self.fx, self.fy = K[0, 0], K[1, 1]
        self.du0 = K[0, 2] - uv[:, 0]  # residual u = fx x/z + (cx - u), whitened
        self.dv0 = K[1, 2] - uv[:, 1]
        self.fx_w = self.fx * sqrt_w
        self.fy_w = self.fy * sqrt_w
        self._pose = None  # bytes of the pose of self._terms
        self._terms = None

    def __call__(self, T_wc: np.ndarray, want_jacobian: bool):
        key = T_wc.tobytes()
        if key != self._pose:
            self._terms, self._pose = self._residuals(T_wc), key
        e, x, y, inv_z, xn, yn, hub = self._terms
        if not want_jacobian:
            return e, None
        m, sqrt_w = self.m, self.sqrt_w
        # Rows of the pinhole derivative a (whitened); J_omega = a x p_c, J_v = -a, written out per row.
        au_x = self.fx * inv_z * sqrt_w
        au_z = -au_x * xn
        av_y = self.fy * inv_z * sqrt_w
        av_z = -av_y * yn
        Jt = np.empty((6, 2 * m))
        Ju, Jv = Jt[:, :m], Jt[:, m:]
        np.negative(au_z, out=Ju[5])
        np.multiply(Ju[5], y, out=Ju[0])
        np.multiply(au_z, x, out=Ju[1])
        Ju[1] -= self.fx_w  # au_x z = fx sqrt_w
        np.multiply(au_x, y, out=Ju[2])
        np.negative(au_x, out=Ju[3])
        Ju[4] = 0.0
        np.negative(av_z, out=Jv[5])
        np.multiply(Jv[5], y, out=Jv[0])
        Jv[0] += self.fy_w  # av_y z = fy sqrt_w
        np.multiply(av_z, x, out=Jv[1])
        np.negative(av_y, out=Jv[4])
        np.multiply(Jv[4], x, out=Jv[2])
        Jv[3] = 0.0
        if hub is not None:
            # huber_residuals' Jacobian rows: t J + c u (u^T J), with tangential t, c = radial - t
            big, tangential, c, u0, u1 = hub
            Jub, Jvb = Jt[:, big], Jt[:, m + big]  # (6, k) each
            uJ = u0 * Jub + u1 * Jvb
            Jt[:, big] = tangential * Jub + (c * u0) * uJ
            Jt[:, m + big] = tangential * Jvb + (c * u1) * uJ
        return e, Jt.T

    def _residuals(self, T_wc: np.ndarray):
        """(e, x, y, 1/z, x/z, y/z, Huber terms of the rows beyond delta or None) at T_wc."""
        m, sqrt_w = self.m, self.sqrt_w
        R_wc, t_wc = T_wc[:3, :3], T_wc[:3, 3]
        x, y, z = R_wc.T @ (self.P - t_wc).T  # (3,M), contiguous rows x, y, z
        inv_z = 1.0 / z
        xn = x * inv_z
        yn = y * inv_z
        e = np.empty(2 * m)
        eu, ev = e[:m], e[m:]
        np.multiply(self.fx * xn + self.du0, sqrt_w, out=eu)
        np.multiply(self.fy * yn + self.dv0, sqrt_w, out=ev)
        hub = self._huber(eu, ev) if self.robust else None
        return e, x, y, inv_z, xn, yn, hub

    @staticmethod
    def _huber(eu, ev):
        """huber_residuals on the rows beyond delta (outliers, a minority), in place; returns what its
        Jacobian needs (rows, tangential, radial - tangential, unit residual), or None."""
        big = np.flatnonzero(eu * eu + ev * ev > HUBER_DELTA * HUBER_DELTA)
        if not len(big):
            return None
        e0, e1 = eu[big], ev[big]
        n = np.sqrt(e0 * e0 + e1 * e1)
        inside = n <= HUBER_DELTA  # sqrt rounded down onto delta: huber_residuals leaves such a row as is
        if inside.any():
            keep = ~inside
            big, e0, e1, n = big[keep], e0[keep], e1[keep], n[keep]
            if not len(big):
                return None
        delta = HUBER_DELTA
        f = np.sqrt(np.maximum(2.0 * delta * n - delta * delta, 0.0))
        tangential = f / n
        eu[big] = e0 * tangential
        ev[big] = e1 * tangential
        radial = delta / f
        return big, tangential, radial - tangential, e0 / n, e1 / n


def projection_residuals(T_wc: np.ndarray, P, uv, sqrt_w, K, robust: bool, want_jacobian: bool):
    """Whitened residuals (2M,) of all points and, if asked, their (2M,6) Jacobian in GTSAM's tangent
    space of T_wc (xi = (omega, v), T_wc Exp(xi)). Rows are ordered u_0..u_{M-1}, then v_0..v_{M-1}
    (one factor holds them all, so the order is free; this one lets every column be written as two
    contiguous runs, and the Jacobian comes back column-major, the layout Eigen takes as is). With
    robust, the rows beyond the Huber delta are replaced as huber_residuals does.

    p_c = R_wc^T (X - t_wc); under T_wc Exp(xi) it moves by -omega x p_c - v, so dp_c/domega = [p_c]_x and
    dp_c/dv = -I; the pinhole derivative is [[fx/z, 0, -fx x/z^2], [0, fy/z, -fy y/z^2]].
    """
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        return _RoundResiduals(P, uv, sqrt_w, K, robust)(T_wc, want_jacobian)


def _vectorized_factor(P, uv, sqrt_w, K, robust):
    residuals = _RoundResiduals(P, uv, sqrt_w, K, robust)

    def error(this, values, H):
        T_wc = values.atPose3(POSE_KEY).matrix()
        e, J = residuals(T_wc, H is not None)
        if H is not None:
            H[0] = J
        return e

    return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(2 * len(P)), [POSE_KEY], error)


def _lm_gtsam(P, uv, sqrt_w, K, robust, T_wc0, iterations):
    graph = gtsam.NonlinearFactorGraph()
    graph.add(_vectorized_factor(P, uv, sqrt_w, K, robust))
    values = gtsam.Values()
    values.insert(POSE_KEY, gtsam.Pose3(T_wc0))
    return gtsam.LevenbergMarquardtOptimizer(graph, values, _lm_params(iterations)).optimize().atPose3(POSE_KEY).matrix()


def _lm_params(iterations: int) -> gtsam.LevenbergMarquardtParams:
    """GTSAM's LM with g2o's damping schedule (ORB-SLAM2's optimizer): on a good step lambda shrinks
    by max(1/3, 1 - (2 rho - 1)^3), on a bad one it grows by a factor that doubles (GTSAM's non-fixed
    lambda factor), with no cap below this problem's scale. GTSAM's defaults (x10 / /10, capped at 1e5)
    stopped below the Hessian's ~1e7 diagonal (whitened pixels): from a start tens of pixels off (the
    frame after a small-baseline initialization while the car turns) every step was still too long at
    1e5 and the pose came back unmoved, every point an outlier."""
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(iterations)
    params.setUseFixedLambdaFactor(False)
    params.setlambdaUpperBound(LAMBDA_UPPER_BOUND)
    return params


def optimize_pose(T_cw, points_w, uv, inv_sigma2, K, outlier=None, chi2_threshold: float = CHI2_MONO,
                  rounds: int = ROUNDS, iterations: int = ITERATIONS_PER_ROUND):
    """Refine one camera pose T_cw against fixed world points, as ORB-SLAM2 PoseOptimization.

    points_w (M,3) world points, uv (M,2) undistorted pixels, inv_sigma2 (M,) 1/sigma^2 of each
    keypoint's pyramid level, K 3x3. Each of `rounds` rounds restarts from the input pose (as ORB-SLAM2
    does), optimises `iterations` LM iterations over the current inliers (Huber, delta sqrt(5.991), in
    the first three rounds), then re-classifies every point: chi2 > chi2_threshold, or a point behind
    the camera, is an outlier; an outlier whose chi2 drops back below is re-included. `outlier` (M,)
    optionally marks points to leave out of the first round (ORB-SLAM2 starts with none).

    Returns (T_cw, outlier (M,) bool, n_inliers). With fewer than 3 points the pose is returned unchanged
    and n_inliers is 0, as ORB-SLAM2.
    """
    T_cw, P, x, w, K, out = _check(T_cw, points_w, uv, inv_sigma2, K, outlier)
    m = len(P)
    if m < 3:
        return T_cw.copy(), np.zeros(m, dtype=bool), 0
    sqrt_w = np.sqrt(w)
    T_wc0 = invert_pose(T_cw)
    T_wc = T_wc0
    robust = True
    last = None  # (inlier mask, kernel) of the last LM run
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for it in range(rounds):
            keep = ~out
            if keep.sum() >= 3:
                # A round whose inliers and kernel equal the last run's would repeat it exactly (same
                # start pose, deterministic solver): its result is T_wc already. Often true of the third.
                if last is None or last[1] != robust or not np.array_equal(last[0], keep):
                    T_wc = _lm_gtsam(P[keep], x[keep], sqrt_w[keep], K, robust, T_wc0, iterations)
                    last = (keep, robust)
            chi2, depth = reprojection_chi2(invert_pose(T_wc), P, x, w, K)
            out = (chi2 > chi2_threshold) | (depth <= 0)
            if it == ROBUST_ROUNDS - 1:
                robust = False
            if m < MIN_EDGES_FOR_MORE_ROUNDS:
                break
    return invert_pose(T_wc), out, int(m - out.sum())
