"""Motion-only bundle adjustment of one frame, as ORB-SLAM2 Optimizer::PoseOptimization.

The tracker calls this twice per frame with 300-1500 points. All projections of one round form one
vectorized residual: numpy computes the (2M,) whitened residual and its (2M,6) Jacobian. Two solvers
run the same Levenberg-Marquardt on it:
- "numpy" (default): GTSAM's LevenbergMarquardtOptimizer with its default parameters, written out for
  the one 6-dof variable (lm_numpy below): same lambda policy, model-fidelity test, stopping rules and
  Pose3 Expmap retraction, without building a factor graph, Values and an optimizer per round and
  without GTSAM's Python callback per evaluation. It reaches the same poses to rounding (1e-12 here)
  and so the same inlier sets; tests/unit/test_optimize_pose.py checks it against GTSAM.
- "gtsam": the same residual in one gtsam.CustomFactor, solved by GTSAM's own optimizer (the reference).

Convention: the variable is the camera pose in the world, T_wc (gtsam.Pose3, as PinholeCamera uses
it), with GTSAM's right perturbation T_wc Exp(xi), xi = (omega, v). The core's T_cw is converted in
and out here.
"""

from __future__ import annotations

import math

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
SOLVERS = ("numpy", "gtsam")

# gtsam.LevenbergMarquardtParams() defaults, which the GTSAM solver uses and lm_numpy reproduces
LM_LAMBDA_INITIAL = 1e-5
LM_LAMBDA_FACTOR = 10.0
LM_LAMBDA_UPPER_BOUND = 1e5
LM_MIN_MODEL_FIDELITY = 1e-3
LM_RELATIVE_ERROR_TOL = 1e-5
LM_ABSOLUTE_ERROR_TOL = 1e-5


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


def pose3_expmap(xi: np.ndarray) -> np.ndarray:
    """4x4 of gtsam.Pose3.Expmap(xi), xi = (omega, v): R = I + a W + b W^2 (Rodrigues), t = V v with
    V = I + b W + c W^2; a = sin th / th, b = (1 - cos th) / th^2, c = (th - sin th) / th^3 (series
    below 1e-5 rad). Scalar arithmetic: a 6-vector is cheaper in floats than in numpy calls."""
    wx, wy, wz, vx, vy, vz = (float(q) for q in xi)
    th2 = wx * wx + wy * wy + wz * wz
    if th2 < 1e-10:
        a, b, c = 1.0 - th2 / 6.0, 0.5 - th2 / 24.0, 1.0 / 6.0 - th2 / 120.0
    else:
        th = math.sqrt(th2)
        s, co = math.sin(th), math.cos(th)
        a, b, c = s / th, (1.0 - co) / th2, (th - s) / (th2 * th)
    # W = [w]x; W^2 = w w^T - th2 I
    xx, yy, zz, xy, xz, yz = wx * wx - th2, wy * wy - th2, wz * wz - th2, wx * wy, wx * wz, wy * wz
    wv = (wy * vz - wz * vy, wz * vx - wx * vz, wx * vy - wy * vx)  # W v
    w2v = (xx * vx + xy * vy + xz * vz, xy * vx + yy * vy + yz * vz, xz * vx + yz * vy + zz * vz)  # W^2 v
    return np.array([
        [1.0 + b * xx, -a * wz + b * xy, a * wy + b * xz, vx + b * wv[0] + c * w2v[0]],
        [a * wz + b * xy, 1.0 + b * yy, -a * wx + b * yz, vy + b * wv[1] + c * w2v[1]],
        [-a * wy + b * xz, a * wx + b * yz, 1.0 + b * zz, vz + b * wv[2] + c * w2v[2]],
        [0.0, 0.0, 0.0, 1.0],
    ])


class _RoundProblem:
    """The residual of one round (fixed points and observations) with the per-point constants
    hoisted out of the LM loop, evaluated with as few numpy passes as possible: the error alone for
    trial steps, error plus normal equations for linearizations. Same residual, Jacobian and Huber
    reformulation as projection_residuals (which the tests compare against GTSAM's own factor).
    The projection of the last pose evaluated is kept: LM linearizes next at the step it just
    accepted, whose error it has computed. Callers silence numpy's divide warnings (points at z = 0)."""

    def __init__(self, P, uv, sqrt_w, K, robust):
        self.PT = np.ascontiguousarray(P.T)  # (3,M): rows x, y, z
        self.m = len(P)
        self.robust = robust
        self.fsu = K[0, 0] * sqrt_w
        self.fsv = K[1, 1] * sqrt_w
        self.nfsv = -self.fsv
        self.cu = (K[0, 2] - uv[:, 0]) * sqrt_w
        self.cv = (K[1, 2] - uv[:, 1]) * sqrt_w
        self._last = (None, None)

    def subset(self, keep: np.ndarray, robust: bool) -> "_RoundProblem":
        sub = object.__new__(_RoundProblem)
        sub.PT = self.PT[:, keep]
        sub.m = sub.PT.shape[1]
        sub.robust = robust
        sub.fsu, sub.fsv, sub.nfsv = self.fsu[keep], self.fsv[keep], self.nfsv[keep]
        sub.cu, sub.cv = self.cu[keep], self.cv[keep]
        sub._last = (None, None)
        return sub

    def _project(self, T_wc):
        """(inv_z, xn, yn, eu, ev, s = eu^2 + ev^2, z) at T_wc, the whitened error before Huber."""
        if self._last[0] is T_wc:
            return self._last[1]
        R_cw = T_wc[:3, :3].T
        pc = R_cw @ self.PT
        pc += (-(R_cw @ T_wc[:3, 3]))[:, None]
        inv_z = 1.0 / pc[2]
        xn = pc[0] * inv_z
        yn = pc[1] * inv_z
        eu = self.fsu * xn
        eu += self.cu
        ev = self.fsv * yn
        ev += self.cv
        s = eu * eu
        s += ev * ev
        out = (inv_z, xn, yn, eu, ev, s, pc[2])
        self._last = (T_wc, out)
        return out

    def chi2(self, T_wc):
        """Per point chi2 = inv_sigma2 |proj - uv|^2 (inf where not finite) and depth."""
        s, z = self._project(T_wc)[5:]
        return np.where(np.isfinite(s), s, np.inf), z

    def error(self, T_wc) -> float:
        """0.5 |r|^2: the squared whitened error, Huber's 2 rho(n) = 2 delta n - delta^2 beyond delta."""
        s = self._project(T_wc)[5]
        total = float(s.sum())
        if self.robust:
            sb = s[s > HUBER_DELTA * HUBER_DELTA]
            if len(sb):
                total += float((2.0 * HUBER_DELTA * np.sqrt(sb) - HUBER_DELTA * HUBER_DELTA - sb).sum())
        return 0.5 * total

    def linearize(self, T_wc):
        """(H = J^T J, g = J^T e, e (2M,), J (2M,6)) at T_wc; rows u_0..u_{M-1}, v_0..v_{M-1}."""
        m = self.m
        inv_z, xn, yn, eu, ev, n2 = self._project(T_wc)[:6]
        fsu, fsv = self.fsu, self.fsv
        Jt = np.empty((6, 2 * m))
        Ju, Jv = Jt[:, :m], Jt[:, m:]
        xy = xn * yn
        # the rows of projection_residuals, factored: Ju = fx sw [xn yn, -(1 + xn^2), yn, -1/z, 0, xn/z],
        # Jv = fy sw [1 + yn^2, -xn yn, -xn, 0, -1/z, yn/z]
        np.multiply(fsu, xy, out=Ju[0])
        np.multiply(xn, xn, out=Ju[1])
        Ju[1] += 1.0
        Ju[1] *= -fsu
        np.multiply(fsu, yn, out=Ju[2])
        fz = fsu * inv_z
        np.negative(fz, out=Ju[3])
        Ju[4] = 0.0
        np.multiply(fz, xn, out=Ju[5])
        np.multiply(yn, yn, out=Jv[0])
        Jv[0] += 1.0
        Jv[0] *= fsv
        np.multiply(self.nfsv, xy, out=Jv[1])
        np.multiply(self.nfsv, xn, out=Jv[2])
        Jv[3] = 0.0
        fz = fsv * inv_z
        np.negative(fz, out=Jv[4])
        np.multiply(fz, yn, out=Jv[5])
        if self.robust:
            # Huber rows (huber_residuals' formulas, applied to the whole (6,M) blocks with per-row
            # scale factors instead of gathering the few big rows: inside delta t = 1, c = 0 leave a row as is)
            big = n2 > HUBER_DELTA * HUBER_DELTA
            if big.any():
                n = np.sqrt(np.where(big, n2, 1.0))
                f = np.where(big, np.sqrt(np.maximum(2.0 * HUBER_DELTA * n - HUBER_DELTA * HUBER_DELTA, 0.0)), n)
                t = f / n
                c = np.where(big, HUBER_DELTA / f, 1.0) - t
                u0 = eu / n
                u1 = ev / n
                uJ = Ju * u0
                uJ += Jv * u1
                Ju *= t
                Ju += uJ * (c * u0)
                Jv *= t
                Jv += uJ * (c * u1)
                eu = eu * t
                ev = ev * t
        e = np.concatenate([eu, ev])
        return Jt @ Jt.T, Jt @ e, e, Jt.T


def lm_numpy(P, uv, sqrt_w, K, robust, T_wc0, iterations):
    """lm_solve on the round of points P with observations uv (see there)."""
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        return lm_solve(_RoundProblem(P, uv, sqrt_w, K, robust), T_wc0, iterations)


def lm_solve(prob: "_RoundProblem", T_wc0, iterations):
    """GTSAM's LevenbergMarquardtOptimizer (default parameters) on the single pose variable.

    Mirrors NonlinearOptimizer::defaultOptimize and LevenbergMarquardtOptimizer::tryLambda: error is
    0.5 |e|^2; each outer iteration linearizes once, then solves (J^T J + lambda I) d = -J^T e for
    growing lambda until a step passes the model-fidelity test (actual / linearized cost decrease >
    1e-3; lambda then shrinks by 10), the cost change falls below 1e-5 of the error, or lambda
    reaches 1e5; the loop stops after `iterations` accepted steps or when the error decrease is below
    1e-5 relative or absolute. Retraction: T_wc Exp(d) (GTSAM's Pose3 Expmap chart). The 6x6 damped
    system is positive definite for lambda > 0, so an LU solve gives GTSAM's Cholesky solution."""
    eye6 = np.eye(6)
    T = np.asarray(T_wc0, np.float64)
    err = prob.error(T)
    lam = LM_LAMBDA_INITIAL
    accepted = 0
    if err <= 0.0 or accepted >= iterations:
        return T
    while True:
        current = err
        H, g, e, J = prob.linearize(T)
        old_lin = 0.5 * float(e @ e)
        while True:  # tryLambda until it says stop
            success = stop = False
            try:
                d = np.linalg.solve(H + lam * eye6, -g)
                solved = bool(np.isfinite(d).all())
            except np.linalg.LinAlgError:  # GTSAM: IndeterminateSystemException
                solved = False
            if solved:
                r = J @ d
                r += e
                lin_change = old_lin - 0.5 * float(r @ r)
                if lin_change >= 0:
                    T_new = T @ pose3_expmap(d)
                    new_err = prob.error(T_new)
                    cost_change = err - new_err
                    if lin_change > np.finfo(float).eps * old_lin:
                        success = cost_change / lin_change > LM_MIN_MODEL_FIDELITY
                    stop = abs(cost_change) < LM_RELATIVE_ERROR_TOL * err
            if success:
                T, err = T_new, new_err
                lam = max(0.0, lam / LM_LAMBDA_FACTOR)
                accepted += 1
                break
            if stop:
                break
            lam *= LM_LAMBDA_FACTOR
            if lam >= LM_LAMBDA_UPPER_BOUND:
                break
        decrease = current - err  # checkConvergence (errorTol 0)
        if accepted >= iterations or err <= 0.0 or not np.isfinite(current):
            return T
        if decrease / current <= LM_RELATIVE_ERROR_TOL or decrease <= LM_ABSOLUTE_ERROR_TOL:
            return T


def optimize_pose(T_cw, points_w, uv, inv_sigma2, K, outlier=None, chi2_threshold: float = CHI2_MONO,
                  rounds: int = ROUNDS, iterations: int = ITERATIONS_PER_ROUND, solver: str = "numpy"):
    """Refine one camera pose T_cw against fixed world points, as ORB-SLAM2 PoseOptimization.

    points_w (M,3) world points, uv (M,2) undistorted pixels, inv_sigma2 (M,) 1/sigma^2 of each
    keypoint's pyramid level, K 3x3. Each of `rounds` rounds restarts from the input pose (as ORB-SLAM2
    does), optimises `iterations` LM iterations over the current inliers (Huber, delta sqrt(5.991), in
    the first three rounds), then re-classifies every point: chi2 > chi2_threshold, or a point behind
    the camera, is an outlier; an outlier whose chi2 drops back below is re-included. `outlier` (M,)
    optionally marks points to leave out of the first round (ORB-SLAM2 starts with none).

    Returns (T_cw, outlier (M,) bool, n_inliers). With fewer than 3 points the pose is returned unchanged
    and n_inliers is 0, as ORB-SLAM2. solver: "numpy" (default) or "gtsam", the same LM (module doc).
    """
    if solver not in SOLVERS:
        raise OptimizationError(f"optimize_pose: solver must be one of {SOLVERS}, got {solver!r}")
    T_cw, P, x, w, K, out = _check(T_cw, points_w, uv, inv_sigma2, K, outlier)
    m = len(P)
    if m < 3:
        return T_cw.copy(), np.zeros(m, dtype=bool), 0
    sqrt_w = np.sqrt(w)
    T_wc0 = invert_pose(T_cw)
    T_wc = T_wc0
    robust = True
    last = None  # (inlier mask, kernel) of the last LM run
    full = _RoundProblem(P, x, sqrt_w, K, True) if solver == "numpy" else None
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for it in range(rounds):
            keep = ~out
            if keep.sum() >= 3:
                # A round whose inliers and kernel equal the last run's would repeat it exactly (same
                # start pose, deterministic solver): its result is T_wc already. Often true of the third.
                if last is None or last[1] != robust or not np.array_equal(last[0], keep):
                    if full is not None:
                        T_wc = lm_solve(full.subset(keep, robust), T_wc0, iterations)
                    else:
                        T_wc = _lm_gtsam(P[keep], x[keep], sqrt_w[keep], K, robust, T_wc0, iterations)
                    last = (keep, robust)
            if full is not None:
                chi2, depth = full.chi2(T_wc)
            else:
                chi2, depth = reprojection_chi2(invert_pose(T_wc), P, x, w, K)
            out = (chi2 > chi2_threshold) | (depth <= 0)
            if it == ROBUST_ROUNDS - 1:
                robust = False
            if m < MIN_EDGES_FOR_MORE_ROUNDS:
                break
    return invert_pose(T_wc), out, int(m - out.sum())
