"""Motion-only bundle adjustment of one frame, as ORB-SLAM2 Optimizer::PoseOptimization.

The tracker calls this twice per frame with 300-1500 points. All projections of one round are one
vectorized residual: numpy computes the (2M,) residual and (2M,6) Jacobian, and a 6x6
Levenberg-Marquardt with g2o's damping schedule (OptimizationAlgorithmLevenberg, as in
optimize/schur_lm.py: lambda from tau times the Hessian's largest diagonal entry, grown until a step
lowers the cost) does the rest. GTSAM's LM was used here before; its damping starts at 1e-5 whatever the
problem's scale and gives up at 1e5, below this Hessian's diagonal (~1e6-1e8 in whitened pixels), so
from a start tens of pixels off (the frame after a small-baseline initialization, while the car turns)
it returned the start pose unmoved with every point an outlier, where g2o converges in a few
iterations. A round whose inliers and kernel equal the previous round's is not solved again (same
start pose, deterministic solver: it would return the same pose).

The variable is the camera pose in the world, T_wc, with the right perturbation T_wc Exp(xi),
xi = (omega, v) (GTSAM's convention, kept for the Jacobian's layout; g2o perturbs T_cw on the left,
the same step up to its sign). The core's T_cw is converted in and out here.
"""

from __future__ import annotations

import numpy as np

from hetslam.errors import OptimizationError
from hetslam.geometry.poses import invert_pose, se3_exp
from hetslam.optimize.robust import CHI2_MONO, HUBER_DELTA, huber_residuals
from hetslam.optimize.schur_lm import GOOD_STEP_LOWER_SCALE, GOOD_STEP_UPPER_SCALE, MAX_TRIALS_AFTER_FAILURE, TAU

ROUNDS = 4                 # ORB-SLAM2: 4 optimizations ...
ITERATIONS_PER_ROUND = 10  # ... of 10 iterations each
ROBUST_ROUNDS = 3          # the Huber kernel is dropped after the third round's classification
MIN_EDGES_FOR_MORE_ROUNDS = 10
ERROR_TOL = 1e-5           # relative and absolute (see _converged)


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


def _lm_g2o(residuals, T_wc: np.ndarray, iterations: int) -> np.ndarray:
    """`iterations` of g2o's Levenberg-Marquardt on one pose; residuals(T_wc, want_jacobian) ->
    (e (2M,), J (2M,6) or None), cost e.e (g2o's robust chi2 when e is Huber-transformed)."""
    lam, ni = 0.0, 2.0
    eye = np.eye(6)
    for it in range(iterations):
        e, J = residuals(T_wc, True)
        current = float(e @ e)
        H = J.T @ J
        b = -(J.T @ e)
        if it == 0:  # g2o computeLambdaInit
            if not np.all(np.isfinite(H)):
                break
            lam = TAU * float(np.max(np.abs(np.diag(H))))
        trials, rho, converged = 0, 0.0, False
        while True:
            try:
                dx = np.linalg.solve(H + lam * eye, b)
            except np.linalg.LinAlgError:
                dx = None
            if dx is not None and np.all(np.isfinite(dx)):
                cand = T_wc @ se3_exp(np.concatenate([dx[3:], dx[:3]]))  # se3_exp takes (v, omega)
                e_new, _ = residuals(cand, False)
                new = float(e_new @ e_new)
                scale = float(dx @ (lam * dx + b)) + 1e-3  # g2o computeScale: the predicted decrease
            else:
                cand, new, scale = None, np.inf, 1e-3
            rho = (current - new) / scale
            if rho > 0 and np.isfinite(new):  # a good step: lambda shrinks
                lam *= max(GOOD_STEP_LOWER_SCALE, min(1.0 - (2.0 * rho - 1.0) ** 3, GOOD_STEP_UPPER_SCALE))
                ni = 2.0
                T_wc = cand
                converged = _converged(current, new)
            else:  # rejected: lambda grows
                lam *= ni
                ni *= 2.0
            trials += 1
            if not (rho < 0 and trials < MAX_TRIALS_AFTER_FAILURE):
                break
        if converged or trials == MAX_TRIALS_AFTER_FAILURE or rho == 0 or not np.isfinite(lam):
            break  # converged, or g2o returns Terminate
    return T_wc


def _converged(before: float, after: float) -> bool:
    """GTSAM's stop rule, kept from when this ran on GTSAM (its relative and absolute error tolerances,
    1e-5, on its error 0.5 e.e): g2o would run all iterations, which moves the pose by ~1e-8 more at
    3x the time (measured on 148 KITTI calls)."""
    decrease = 0.5 * (before - after)
    return decrease <= ERROR_TOL or decrease <= ERROR_TOL * 0.5 * before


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
                    Pk, xk, wk, rk = P[keep], x[keep], sqrt_w[keep], robust
                    T_wc = _lm_g2o(lambda T, jac: projection_residuals(T, Pk, xk, wk, K, rk, jac), T_wc0, iterations)
                    last = (keep, robust)
            chi2, depth = reprojection_chi2(invert_pose(T_wc), P, x, w, K)
            out = (chi2 > chi2_threshold) | (depth <= 0)
            if it == ROBUST_ROUNDS - 1:
                robust = False
            if m < MIN_EDGES_FOR_MORE_ROUNDS:
                break
    return invert_pose(T_wc), out, int(m - out.sum())
