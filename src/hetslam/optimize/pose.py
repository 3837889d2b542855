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
from hetslam.optimize.robust import CHI2_MONO, HUBER_DELTA, huber_residuals

POSE_KEY = gtsam.symbol("x", 0)
ROUNDS = 4                 # ORB-SLAM2: 4 optimizations ...
ITERATIONS_PER_ROUND = 10  # ... of 10 iterations each
ROBUST_ROUNDS = 3          # the Huber kernel is dropped after the third round's classification
MIN_EDGES_FOR_MORE_ROUNDS = 10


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


def _project(R_cw, t_cw, P, K):
    Pc = P @ R_cw.T + t_cw
    z = Pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_z = 1.0 / z
        proj = np.stack([K[0, 0] * Pc[:, 0] * inv_z + K[0, 2], K[1, 1] * Pc[:, 1] * inv_z + K[1, 2]], axis=1)
    return Pc, inv_z, proj


def reprojection_chi2(T_cw, points_w, uv, inv_sigma2, K):
    """Per-point chi2 = inv_sigma2 |proj - uv|^2 and depth (M,), for outlier classification."""
    Pc, _, proj = _project(T_cw[:3, :3], T_cw[:3, 3], points_w, K)
    with np.errstate(invalid="ignore", over="ignore"):
        chi2 = inv_sigma2 * np.sum((proj - uv) ** 2, axis=1)
    chi2[~np.isfinite(chi2)] = np.inf
    return chi2, Pc[:, 2]


def projection_residuals(T_wc: np.ndarray, P, uv, sqrt_w, K, robust: bool, want_jacobian: bool):
    """Whitened residuals (2M,) of all points and, if asked, their (2M,6) Jacobian in GTSAM's tangent
    space of T_wc (xi = (omega, v), T_wc Exp(xi)). Rows are ordered u_0..u_{M-1}, then v_0..v_{M-1}
    (one factor holds them all, so the order is free; this one lets every column be written as two
    contiguous runs, and the Jacobian comes back column-major, the layout Eigen takes as is).

    p_c = R_wc^T (X - t_wc); under T_wc Exp(xi) it moves by -omega x p_c - v, so dp_c/domega = [p_c]_x and
    dp_c/dv = -I; the pinhole derivative is [[fx/z, 0, -fx x/z^2], [0, fy/z, -fy y/z^2]].
    """
    m = len(P)
    R_wc, t_wc = T_wc[:3, :3], T_wc[:3, 3]
    pc = R_wc.T @ (P - t_wc).T  # (3,M), contiguous rows x, y, z
    x, y, z = pc[0], pc[1], pc[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_z = 1.0 / z
    fx, fy = K[0, 0], K[1, 1]
    xn = x * inv_z
    yn = y * inv_z
    e = np.empty(2 * m)
    eu, ev = e[:m], e[m:]
    np.multiply(fx * xn + (K[0, 2] - uv[:, 0]), sqrt_w, out=eu)
    np.multiply(fy * yn + (K[1, 2] - uv[:, 1]), sqrt_w, out=ev)
    Jt = None
    if want_jacobian:
        # Rows of the pinhole derivative a (whitened); J_omega = a x p_c, J_v = -a, written out per row.
        au_x = fx * inv_z * sqrt_w
        au_z = -au_x * xn
        av_y = fy * inv_z * sqrt_w
        av_z = -av_y * yn
        Jt = np.empty((6, 2 * m))
        Ju, Jv = Jt[:, :m], Jt[:, m:]
        np.multiply(-au_z, y, out=Ju[0])
        np.multiply(au_z, x, out=Ju[1])
        Ju[1] -= fx * sqrt_w  # au_x z = fx sqrt_w
        np.multiply(au_x, y, out=Ju[2])
        np.negative(au_x, out=Ju[3])
        Ju[4] = 0.0
        np.negative(au_z, out=Ju[5])
        np.multiply(-av_z, y, out=Jv[0])
        Jv[0] += fy * sqrt_w  # av_y z = fy sqrt_w
        np.multiply(av_z, x, out=Jv[1])
        np.multiply(-av_y, x, out=Jv[2])
        Jv[3] = 0.0
        np.negative(av_y, out=Jv[4])
        np.negative(av_z, out=Jv[5])
    if robust:
        # Huber changes only the rows beyond delta (outliers, a minority): transform those alone
        big = np.flatnonzero(eu * eu + ev * ev > HUBER_DELTA * HUBER_DELTA)
        if len(big):
            Jb = None if Jt is None else (Jt[:, big].T, Jt[:, m + big].T)
            rb, Jb = huber_residuals(np.column_stack([eu[big], ev[big]]), Jb)
            eu[big], ev[big] = rb[:, 0], rb[:, 1]
            if Jt is not None:
                Jt[:, big] = Jb[0].T
                Jt[:, m + big] = Jb[1].T
    return e, (None if Jt is None else Jt.T)


def _vectorized_factor(P, uv, sqrt_w, K, robust):
    def error(this, values, H):
        T_wc = values.atPose3(POSE_KEY).matrix()
        e, J = projection_residuals(T_wc, P, uv, sqrt_w, K, robust, H is not None)
        if H is not None:
            H[0] = J
        return e

    return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(2 * len(P)), [POSE_KEY], error)


def _lm_gtsam(P, uv, sqrt_w, K, robust, T_wc0, iterations):
    graph = gtsam.NonlinearFactorGraph()
    graph.add(_vectorized_factor(P, uv, sqrt_w, K, robust))
    values = gtsam.Values()
    values.insert(POSE_KEY, gtsam.Pose3(T_wc0))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(iterations)
    return gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize().atPose3(POSE_KEY).matrix()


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
