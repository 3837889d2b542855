"""Levenberg-Marquardt bundle adjustment as array code with an explicit Schur complement: g2o's
BlockSolver_6_3 with OptimizationAlgorithmLevenberg, which ORB-SLAM2's LocalBundleAdjustment runs.

Every observation is linearized at once (vectorized residuals, analytic Jacobians of the SE3 left
perturbation and of the point), Huber enters as g2o's robust kernel does (IRLS: the information of
an observation scaled by rho'(chi2), the cost summed over rho(chi2)), the 3x3 point blocks are
inverted in closed form for all points together, the reduced camera system
S = Hcc + lambda I - W (V + lambda I)^-1 W^T is assembled as one dense matrix product (free cameras
are few: ORB-SLAM2's local window, 15 here; the point blocks are many), solved by a dense Cholesky,
and the points follow by back-substitution. The damping is g2o's: lambda starts at 1e-5 times the
largest Hessian diagonal entry, a step is kept when the cost fell (rho > 0) and lambda shrinks by
max(1/3, min(2/3, 1 - (2 rho - 1)^3)); a rejected step multiplies lambda by nu (2, doubling after
each rejection) and is tried again, at most 10 times per iteration.

Pure array math: numpy and scipy, nothing of the map, GTSAM or the accel backends. The dense
product runs on BLAS; with the multi-threaded OpenBLAS on a loaded 2-core box it is many times
slower than single-threaded, which is why hetslam sets OPENBLAS_NUM_THREADS=1 (hetslam/__init__.py).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.linalg

TAU = 1e-5                   # g2o OptimizationAlgorithmLevenberg::_tau (initial lambda scale)
GOOD_STEP_LOWER_SCALE = 1.0 / 3.0
GOOD_STEP_UPPER_SCALE = 2.0 / 3.0
MAX_TRIALS_AFTER_FAILURE = 10  # g2o's maxTrialsAfterFailure


@dataclass(frozen=True)
class SchurStructure:
    """What stays the same over one LM run. Observations are sorted by camera (schur_lm does it), so
    that the free observations of each free camera are one slice; per-observation quantities are kept
    as (k, M) arrays (a row per component): numpy's loops then run over M, not over 3 or 6."""

    cam: np.ndarray        # (M,) camera index of each observation, ascending
    pt: np.ndarray         # (M,) point index of each observation
    on_free: np.ndarray    # (M,) bool: the camera is a variable
    pt_free: np.ndarray    # (M_free,) point index of each free observation
    cam_slices: list       # per free camera, the slice of its observations among the free ones
    z_index: np.ndarray    # (6, 3, M_free) flat index into the dense (6F, 3P) Z of each block entry
    z_unique: bool         # no camera observes a point twice: Z entries can be assigned, not added
    n_free: int
    n_points: int
    scratch: dict          # arrays reused over the iterations (see _buf)


def _buf(st: SchurStructure, name: str, shape: tuple) -> np.ndarray:
    """A scratch array of one LM run, reused over its iterations: on this machine a fresh array of a
    megabyte costs its page faults every time (glibc hands large blocks back to the kernel), which
    made up a third of an iteration."""
    a = st.scratch.get(name)
    if a is None or a.shape != shape:
        a = st.scratch[name] = np.empty(shape)
    return a


def schur_structure(cam: np.ndarray, pt: np.ndarray, free: np.ndarray, n_points: int) -> SchurStructure:
    """The structure for observations linking cameras `cam` (M,, ascending) and points `pt` (M,);
    free (C,) bool says which cameras are variables."""
    cam = np.asarray(cam, np.int64)
    pt = np.asarray(pt, np.int64)
    free = np.asarray(free, bool)
    if len(cam) > 1 and np.any(np.diff(cam) < 0):
        raise ValueError("schur_structure: observations must be sorted by camera")
    free_index = np.cumsum(free) - 1
    free_index[~free] = -1
    on_free = free_index[cam] >= 0
    fc = free_index[cam][on_free]
    n_free = int(free.sum())
    bounds = np.searchsorted(fc, np.arange(n_free + 1))
    slices = [slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]
    pf = pt[on_free]
    # Z (6F, 3P): row 6 f + r, column 3 p + a
    base = fc * (18 * n_points) + 3 * pf
    offs = (np.arange(6)[:, None] * (3 * n_points) + np.arange(3)[None, :])[:, :, None]
    unique = len(np.unique(fc * n_points + pf)) == len(pf)
    return SchurStructure(cam, pt, on_free, pf, slices, offs + base[None, None, :], unique, n_free, n_points, {})


def so3_hat(w: np.ndarray) -> np.ndarray:
    """(n,3) -> (n,3,3) skew matrices."""
    z = np.zeros(len(w))
    return np.stack([np.stack([z, -w[:, 2], w[:, 1]], -1),
                     np.stack([w[:, 2], z, -w[:, 0]], -1),
                     np.stack([-w[:, 1], w[:, 0], z], -1)], 1)


def se3_exp(delta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation (n,3,3) and translation (n,3) of exp(delta) for delta (n,6) = (omega, upsilon), the
    order and the formula of g2o's SE3Quat::exp (rotation by Rodrigues, translation V(omega) upsilon)."""
    w, v = delta[:, :3], delta[:, 3:]
    th2 = np.einsum("ni,ni->n", w, w)
    th = np.sqrt(th2)
    small = th < 1e-5
    ths = np.where(small, 1.0, th)
    a = np.where(small, 1.0 - th2 / 6.0, np.sin(ths) / ths)
    b = np.where(small, 0.5 - th2 / 24.0, (1.0 - np.cos(ths)) / (ths * ths))
    c = np.where(small, 1.0 / 6.0 - th2 / 120.0, (ths - np.sin(ths)) / (ths * ths * ths))
    W = so3_hat(w)
    W2 = W @ W
    eye = np.eye(3)
    R = eye + a[:, None, None] * W + b[:, None, None] * W2
    V = eye + b[:, None, None] * W + c[:, None, None] * W2
    return R, np.einsum("nij,nj->ni", V, v)


def _camera_points(R, t, X, st: SchurStructure, tag: str = ""):
    """Camera-frame points Pc (3,M) of every observation and the rotations R[cam] as (3,3,M), in
    scratch arrays (tag: another set, so that a trial step does not overwrite the linearization's)."""
    m = len(st.cam)
    Rm = np.take(np.ascontiguousarray(R.transpose(1, 2, 0)), st.cam, axis=2, out=_buf(st, "Rm" + tag, (3, 3, m)),
                 mode="clip")
    Xm = np.take(np.ascontiguousarray(X.T), st.pt, axis=1, out=_buf(st, "Xm" + tag, (3, m)), mode="clip")
    Pc = np.take(np.ascontiguousarray(t.T), st.cam, axis=1, out=_buf(st, "Pc" + tag, (3, m)), mode="clip")
    tmp = _buf(st, "tmp3", (3, m))
    for j in range(3):
        np.multiply(Rm[:, j], Xm[j], out=tmp)
        Pc += tmp
    return Pc, Rm


def _residuals(Pc, uv_t, K):
    """Residuals (2,M) = projection - uv (uv_t: (2,M))."""
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        iz = 1.0 / Pc[2]
        e = np.empty((2, Pc.shape[1]))
        e[0] = K[0, 0] * Pc[0] * iz + K[0, 2] - uv_t[0]
        e[1] = K[1, 1] * Pc[1] * iz + K[1, 2] - uv_t[1]
    return e


def robust_cost(chi2: np.ndarray, delta: float | None) -> tuple[float, np.ndarray]:
    """(sum of rho(chi2), rho'(chi2)) with g2o's RobustKernelHuber (rho = chi2 inside delta^2,
    2 delta sqrt(chi2) - delta^2 outside); delta None: no kernel (rho = chi2, rho' = 1)."""
    if delta is None:
        return float(chi2.sum()), np.ones_like(chi2)
    d2 = delta * delta
    out = chi2 > d2
    if not out.any():
        return float(chi2.sum()), np.ones_like(chi2)
    s = np.sqrt(np.where(out, chi2, 1.0))
    rho = np.where(out, 2.0 * delta * s - d2, chi2)
    return float(rho.sum()), np.where(out, delta / s, 1.0)


def _cost(R, t, X, st, uv_t, info, K, delta) -> float:
    Pc, _ = _camera_points(R, t, X, st, tag="trial")
    e = _residuals(Pc, uv_t, K)
    with np.errstate(over="ignore", invalid="ignore"):
        chi2 = info * (e[0] * e[0] + e[1] * e[1])
        cost, _ = robust_cost(chi2, delta)
    return cost if np.isfinite(cost) else np.inf


@dataclass
class NormalEquations:
    """The Gauss-Newton system of one linearization, in blocks: camera blocks Hcc (F,6,6), point
    blocks V (P,3,3), the gradients bc (F,6), bp (P,3) (b = -J^T Omega e, g2o's sign), and the
    camera-point blocks W_i = scu_i Jxu_i^T + scv_i Jxv_i^T (6x3) of the free observations as their
    factors: the weighted camera Jacobian rows scu, scv (6,M_free) and the point Jacobian rows
    Jxu, Jxv (3,M_free)."""

    Hcc: np.ndarray
    V: np.ndarray
    scu: np.ndarray
    scv: np.ndarray
    Jxu: np.ndarray
    Jxv: np.ndarray
    bc: np.ndarray
    bp: np.ndarray
    st: SchurStructure


# the 6 entries (a <= b) of a symmetric 3x3 block
_SYM3 = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


def linearize(R, t, X, st: SchurStructure, uv_t, info, K, delta) -> tuple[NormalEquations, float]:
    """The normal equations at (R, t, X) and the robust cost there (uv_t: (2,M))."""
    Pc, Rm = _camera_points(R, t, X, st)
    e = _residuals(Pc, uv_t, K)
    chi2 = info * (e[0] * e[0] + e[1] * e[1])
    cost, w = robust_cost(chi2, delta)
    s = info * w  # g2o: robustInformation = rho'(chi2) * Omega, Omega = inv_sigma2 I
    x, y, z = Pc
    iz = 1.0 / z
    fx, fy = K[0, 0], K[1, 1]
    a, c = fx * iz, fy * iz                        # d(u,v)/d(x,y)
    bu, dv = -fx * x * iz * iz, -fy * y * iz * iz  # d(u,v)/dz
    # point Jacobian rows (3,M): d(u,v)/dX = dproj/dPc @ R
    Jxu = a * Rm[0] + bu * Rm[2]
    Jxv = c * Rm[1] + dv * Rm[2]
    # point blocks and gradients, summed per point over all observations (fixed cameras included)
    su, sv = s * Jxu, s * Jxv
    n_p = st.n_points
    V = np.empty((n_p, 3, 3))
    for i, j in _SYM3:
        V[:, i, j] = np.bincount(st.pt, su[i] * Jxu[j] + sv[i] * Jxv[j], minlength=n_p)
        V[:, j, i] = V[:, i, j]
    bpo = -(su * e[0] + sv * e[1])
    bp = np.stack([np.bincount(st.pt, bpo[i], minlength=n_p) for i in range(3)], axis=1)
    # camera Jacobian rows (6,M_free) for the left perturbation exp(omega, upsilon) T_cw:
    # dPc/domega = -[Pc]x, dPc/dupsilon = I
    f = st.on_free
    af, cf, bf, dvf = a[f], c[f], bu[f], dv[f]
    xf, yf, zf = x[f], y[f], z[f]
    # B = [Jcu; Jcv; eu; ev] (14,M_free), A = s [Jcu; Jcv] (12,M_free), written in place
    mf = len(af)
    B = _buf(st, "B", (14, mf))
    np.multiply(bf, yf, out=B[0])
    np.subtract(af * zf, bf * xf, out=B[1])
    np.multiply(-af, yf, out=B[2])
    B[3] = af
    B[4] = 0.0
    B[5] = bf
    np.subtract(dvf * yf, cf * zf, out=B[6])
    np.multiply(-dvf, xf, out=B[7])
    np.multiply(cf, xf, out=B[8])
    B[9] = 0.0
    B[10] = cf
    B[11] = dvf
    np.compress(f, e, axis=1, out=B[12:])
    A = np.multiply(B[:12], s[f], out=_buf(st, "A", (12, mf)))
    scu, scv = A[:6], A[6:]
    Hcc = np.empty((st.n_free, 6, 6))
    bc = np.empty((st.n_free, 6))
    for k, sl in enumerate(st.cam_slices):  # per free camera one product over its slice of rows
        G = A[:, sl] @ B[:, sl].T
        Hcc[k] = G[:6, :6] + G[6:, 6:12]
        bc[k] = -(G[:6, 12] + G[6:, 13])
    return NormalEquations(Hcc, V, scu, scv, Jxu[:, f], Jxv[:, f], bc, bp, st), cost


def cholesky_sym3(A: np.ndarray):
    """The inverse M = L^-1 of the Cholesky factor L (A = L L^T) of symmetric 3x3 matrices A (P,3,3),
    all at once, as its six entries (m00, m10, m11, m20, m21, m22) of (P,); None when one of them is
    not positive definite."""
    a, b, c = A[:, 0, 0], A[:, 0, 1], A[:, 0, 2]
    d, e, f = A[:, 1, 1], A[:, 1, 2], A[:, 2, 2]
    if not np.all(a > 0):
        return None
    l00 = np.sqrt(a)
    l10, l20 = b / l00, c / l00
    r11 = d - l10 * l10
    if not np.all(r11 > 0):
        return None
    l11 = np.sqrt(r11)
    l21 = (e - l20 * l10) / l11
    r22 = f - l20 * l20 - l21 * l21
    if not np.all(r22 > 0):
        return None
    l22 = np.sqrt(r22)
    m00, m11, m22 = 1.0 / l00, 1.0 / l11, 1.0 / l22
    m10 = -l10 * m00 * m11
    m21 = -l21 * m11 * m22
    m20 = -(l20 * m00 + l21 * m10) * m22
    return m00, m10, m11, m20, m21, m22


def solve_damped(ne: NormalEquations, lam: float) -> tuple[np.ndarray, np.ndarray] | None:
    """Camera steps (F,6) and point steps (P,3) of (H + lam I) dx = b by the Schur complement on the
    points; None when the damped system is not positive definite (g2o: the solver failed).

    With V + lam I = L L^T per point and M = L^-1: W V^-1 W^T = Z Z^T for Z = W M^T, so the reduced
    camera system is S = Hcc + lam I - Z Z^T (one dense symmetric product), its right side
    bc - Z q with q = M bp, and the points follow as dp = M^T (q - Z^T dc)."""
    st = ne.st
    n_free, n_points = len(ne.Hcc), len(ne.V)
    m = cholesky_sym3(ne.V + lam * np.eye(3))
    if m is None:
        return None
    m00, m10, m11, m20, m21, m22 = m
    q = np.stack([m00 * ne.bp[:, 0], m10 * ne.bp[:, 0] + m11 * ne.bp[:, 1],
                  m20 * ne.bp[:, 0] + m21 * ne.bp[:, 1] + m22 * ne.bp[:, 2]], axis=1)
    if n_free == 0:
        dc = np.zeros(0)
        u = q
    else:
        # Z_i = W_i M^T = scu_i (M Jxu_i)^T + scv_i (M Jxv_i)^T for the point's M
        pf = st.pt_free
        n00, n10, n11, n20, n21, n22 = m00[pf], m10[pf], m11[pf], m20[pf], m21[pf], m22[pf]
        ju, jv = ne.Jxu, ne.Jxv
        gu = np.stack([n00 * ju[0], n10 * ju[0] + n11 * ju[1], n20 * ju[0] + n21 * ju[1] + n22 * ju[2]])
        gv = np.stack([n00 * jv[0], n10 * jv[0] + n11 * jv[1], n20 * jv[0] + n21 * jv[1] + n22 * jv[2]])
        mf = len(pf)
        Zo = np.multiply(ne.scu[:, None, :], gu[None, :, :], out=_buf(st, "Zo", (6, 3, mf)))
        Zo += np.multiply(ne.scv[:, None, :], gv[None, :, :], out=_buf(st, "Zo2", (6, 3, mf)))
        Z = _buf(st, "Z", (6 * n_free * 3 * n_points,))
        if st.z_unique:
            Z.fill(0.0)
            Z[st.z_index] = Zo
        else:
            Z[:] = np.bincount(st.z_index.reshape(-1), Zo.reshape(-1), minlength=len(Z))
        Z = Z.reshape(6 * n_free, 3 * n_points)
        S = Z @ Z.T
        np.negative(S, out=S)
        diag = np.arange(n_free)
        S.reshape(n_free, 6, n_free, 6)[diag, :, diag, :] += ne.Hcc + lam * np.eye(6)  # the block diagonal
        rhs = ne.bc.reshape(-1) - Z @ q.reshape(-1)
        try:
            dc = scipy.linalg.cho_solve(scipy.linalg.cho_factor(S, lower=True, check_finite=False), rhs,
                                        check_finite=False)
        except (np.linalg.LinAlgError, ValueError):
            return None
        if not np.all(np.isfinite(dc)):
            return None
        u = q - (Z.T @ dc).reshape(n_points, 3)
    dp = np.stack([m00 * u[:, 0] + m10 * u[:, 1] + m20 * u[:, 2], m11 * u[:, 1] + m21 * u[:, 2], m22 * u[:, 2]],
                  axis=1)
    return dc.reshape(n_free, 6), dp


def _apply(R, t, X, free, dc, dp):
    """exp(dc) T_cw for the free cameras (g2o VertexSE3Expmap::oplusImpl), X + dp for the points."""
    R2, t2 = R.copy(), t.copy()
    if len(dc):
        dR, dt = se3_exp(dc)
        R2[free] = dR @ R[free]
        t2[free] = np.einsum("nij,nj->ni", dR, t[free]) + dt
    return R2, t2, X + dp


def schur_lm(R: np.ndarray, t: np.ndarray, X: np.ndarray, free: np.ndarray, cam: np.ndarray, pt: np.ndarray,
             uv: np.ndarray, info: np.ndarray, K: np.ndarray, iterations: int, huber_delta: float | None = None,
             should_stop: Callable[[], bool] | None = None):
    """Levenberg-Marquardt over cameras T_cw = (R (C,3,3), t (C,3)), of which `free` (C,) are
    variables, and points X (P,3), all variables, from observations (cam (M,), pt (M,), uv (M,2),
    info (M,) = inv_sigma2) with the pinhole K (skew ignored, as g2o's EdgeSE3ProjectXYZ).

    `iterations` of g2o's OptimizationAlgorithmLevenberg::solve; should_stop is asked before every
    iteration (g2o's force-stop flag as SparseOptimizer::optimize asks it). huber_delta: g2o's Huber
    kernel on chi2 (None: no kernel). The caller keeps the system well posed (every point seen at
    least twice; points seen only from fixed cameras are fine).
    Returns (R, t, X, iterations done)."""
    R = np.asarray(R, np.float64)
    t = np.asarray(t, np.float64)
    X = np.asarray(X, np.float64)
    free = np.asarray(free, bool)
    order = np.argsort(np.asarray(cam), kind="stable")  # observations by camera: one slice per camera
    uv = np.ascontiguousarray(np.asarray(uv, np.float64)[order].T)
    info = np.asarray(info, np.float64)[order]
    st = schur_structure(np.asarray(cam)[order], np.asarray(pt)[order], free, len(X))
    lam, ni = 0.0, 2.0
    done = 0
    for it in range(iterations):
        if should_stop is not None and should_stop():
            break
        ne, current = linearize(R, t, X, st, uv, info, K, huber_delta)
        if it == 0:  # g2o computeLambdaInit: tau times the largest diagonal entry of the Hessian
            diag = np.concatenate([np.einsum("nii->ni", ne.Hcc).reshape(-1), np.einsum("nii->ni", ne.V).reshape(-1)])
            if not np.all(np.isfinite(diag)):
                break
            lam = TAU * float(np.max(np.abs(diag)))
            ni = 2.0
        done += 1
        trials, rho = 0, 0.0
        while True:
            step = solve_damped(ne, lam)
            if step is None:
                new, cand = np.inf, None
            else:
                cand = _apply(R, t, X, free, *step)
                new = _cost(*cand, st, uv, info, K, huber_delta)
            if step is not None:
                dx = np.concatenate([step[0].reshape(-1), step[1].reshape(-1)])
                b = np.concatenate([ne.bc.reshape(-1), ne.bp.reshape(-1)])
                scale = float(dx @ (lam * dx + b)) + 1e-3  # g2o computeScale: the predicted decrease
            else:
                scale = 1e-3
            rho = (current - new) / scale
            if rho > 0 and np.isfinite(new):  # g2o: a good step, lambda shrinks
                alpha = min(1.0 - (2.0 * rho - 1.0) ** 3, GOOD_STEP_UPPER_SCALE)
                lam *= max(GOOD_STEP_LOWER_SCALE, alpha)
                ni = 2.0
                R, t, X = cand
            else:  # rejected: back to the last state, lambda grows
                lam *= ni
                ni *= 2.0
            trials += 1
            if not (rho < 0 and trials < MAX_TRIALS_AFTER_FAILURE):
                break
        if trials == MAX_TRIALS_AFTER_FAILURE or rho == 0 or not np.isfinite(lam):
            break  # g2o returns Terminate: SparseOptimizer::optimize stops
    return R, t, X, done
