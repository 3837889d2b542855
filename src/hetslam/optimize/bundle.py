"""Bundle adjustment of keyframe poses and map points, as ORB-SLAM2
Optimizer::LocalBundleAdjustment (robust pass, outlier marking, clean second pass) and
Optimizer::GlobalBundleAdjustemnt (second_pass_iterations=0).

Two solvers run the LM passes (solver="gtsam" | "schur"); the passes, the outlier rules and the
result are the same. "schur" is optimize/schur_lm.py: g2o's Levenberg-Marquardt with the Schur
complement on the points (ORB-SLAM2's own solver) as array code. "gtsam" is described here:

Free keyframes are gtsam.Pose3 variables holding T_wc (GTSAM's camera-in-world convention) and observe
points through GenericProjectionFactorCal3_S2; fixed keyframes are not variables at all: their
observations are TriangulationFactorCal3_S2 on the point alone, with the camera held constant.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import gtsam
import numpy as np

from hetslam.errors import OptimizationError
from hetslam.geometry.poses import invert_pose
from hetslam.optimize.robust import CHI2_MONO, HUBER_DELTA
from hetslam.optimize.schur_lm import schur_lm

LOCAL_BA_ITERATIONS = 5        # ORB-SLAM2 LocalBundleAdjustment: optimize(5) ...
SECOND_PASS_ITERATIONS = 10    # ... then optimize(10) without outliers and without the robust kernel
SOLVERS = ("gtsam", "schur")
# The local mapper's default solver: schur, ~5x faster than GTSAM's LM on the recorded KITTI 07 local
# BAs (benchmarks/bench_local_ba.py; outlier flags differ on 0.007 % of observations, KITTI ATE 0.317 %
# vs 0.320 %), and like ORB-SLAM2's g2o it runs all 5 + 10 iterations (GTSAM stops a pass early). On
# the simulator corridor the loop-closed ATE is the same (7.70 mm vs 7.69) and the run without loop
# closing drifts less (19.9 mm vs 26.4): docs/realtime.md. The initial map's and the global BA stay gtsam.
LOCAL_BA_SOLVER = "schur"


@dataclass(frozen=True)
class BAResult:
    """poses {kf_id: T_cw} (all input keyframes; fixed ones unchanged), points {pt_id: xyz} (all input
    points; those with fewer than 2 usable observations unchanged), outlier_obs (K,) bool: chi2 > 5.991
    or negative depth at the end. initial_chi2 / final_chi2: sum of chi2 over the final non-outlier
    observations before and after; n_optimized_points: points that were variables.
    iterations: LM iterations done over both passes; stopped: should_stop ended the run early."""

    poses: dict
    points: dict
    outlier_obs: np.ndarray
    initial_chi2: float
    final_chi2: float
    n_optimized_points: int
    iterations: int = 0       # LM iterations done, both passes together
    stopped: bool = False     # should_stop ended the run early


def _check(poses, fixed, points, obs, K):
    if not poses:
        raise OptimizationError("bundle_adjust: no keyframe poses given")
    fixed = set(fixed)
    unknown = fixed - set(poses)
    if unknown:
        raise OptimizationError(f"bundle_adjust: fixed keyframes {sorted(unknown)[:5]} are not among the poses")
    if not fixed:
        raise OptimizationError("bundle_adjust: no keyframe is fixed; monocular BA needs fixed keyframes for its gauge")
    try:
        kf_ids, pt_ids, uv, inv_sigma2 = obs
    except (TypeError, ValueError):
        raise OptimizationError("bundle_adjust: obs must be (kf_ids (K,), pt_ids (K,), uv (K,2), inv_sigma2 (K,))")
    kf_ids = np.asarray(kf_ids).reshape(-1)
    pt_ids = np.asarray(pt_ids).reshape(-1)
    uv = np.asarray(uv, dtype=np.float64)
    inv_sigma2 = np.asarray(inv_sigma2, dtype=np.float64).reshape(-1)
    k = len(kf_ids)
    if k == 0:
        raise OptimizationError("bundle_adjust: no observations")
    if pt_ids.shape != (k,) or uv.shape != (k, 2) or inv_sigma2.shape != (k,):
        raise OptimizationError(f"bundle_adjust: obs arrays disagree in length: kf_ids {kf_ids.shape}, pt_ids "
                                f"{pt_ids.shape}, uv {uv.shape}, inv_sigma2 {inv_sigma2.shape}")
    if not (np.all(np.isfinite(uv)) and np.all(inv_sigma2 > 0)):
        raise OptimizationError("bundle_adjust: uv must be finite and inv_sigma2 positive")
    missing_kf = set(kf_ids.tolist()) - set(poses)
    if missing_kf:
        raise OptimizationError(f"bundle_adjust: observations refer to unknown keyframes {sorted(missing_kf)[:5]}")
    missing_pt = set(pt_ids.tolist()) - set(points)
    if missing_pt:
        raise OptimizationError(f"bundle_adjust: observations refer to unknown points {sorted(missing_pt)[:5]}")
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise OptimizationError(f"bundle_adjust: K must be 3x3, got {K.shape}")
    return fixed, kf_ids, pt_ids, uv, inv_sigma2, K


def observation_chi2(poses_cw: dict, points: dict, kf_ids, pt_ids, uv, inv_sigma2, K, unique=None):
    """chi2 (K,) and depth (K,) of every observation under the given poses and points (vectorized).
    unique: (kf_u, kf_inv, pt_u, pt_inv) of np.unique(kf_ids / pt_ids, return_inverse=True), when the
    caller has them already (bundle_adjust evaluates the same observations three times)."""
    if unique is None:
        kf_u, kf_inv = np.unique(kf_ids, return_inverse=True)
        pt_u, pt_inv = np.unique(pt_ids, return_inverse=True)
    else:
        kf_u, kf_inv, pt_u, pt_inv = unique
    T = np.stack([poses_cw[k] for k in kf_u.tolist()])[kf_inv]
    R, t = T[:, :3, :3], T[:, :3, 3]
    X = np.stack([points[p] for p in pt_u.tolist()])[pt_inv]
    Pc = np.einsum("kij,kj->ki", R, X) + t
    z = Pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        u = K[0, 0] * Pc[:, 0] / z + K[0, 2]
        v = K[1, 1] * Pc[:, 1] / z + K[1, 2]
        chi2 = inv_sigma2 * ((u - uv[:, 0]) ** 2 + (v - uv[:, 1]) ** 2)
    chi2[~np.isfinite(chi2)] = np.inf
    return chi2, z


class _Problem:
    """What both LM passes share, built once per bundle_adjust: the observations as Python lists (the
    per-factor loop indexes lists, not arrays), GTSAM keys, the calibration, the fixed keyframes'
    cameras and one noise model per pyramid level (inv_sigma2) and robustness."""

    def __init__(self, poses_cw, fixed, kf_ids, pt_ids, uv, inv_sigma2, K):
        self.cal = gtsam.Cal3_S2(K[0, 0], K[1, 1], K[0, 1], K[0, 2], K[1, 2])
        self.kf_ids, self.pt_ids = kf_ids, pt_ids
        self.kf_list, self.pt_list = kf_ids.tolist(), pt_ids.tolist()
        # gtsam.symbol(c, j) is (ord(c) << 56) | j: compute the keys for all observations at once.
        self.x_keys = ((ord("x") << 56) | kf_ids).tolist()
        self.l_keys = ((ord("l") << 56) | pt_ids).tolist()
        self.uv = list(uv)  # (2,) rows, as the factors take them
        self.on_fixed = np.isin(kf_ids, np.fromiter(fixed, np.int64, len(fixed)))
        self.pt_u, self.pt_inv = np.unique(pt_ids, return_inverse=True)
        self.unique = np.unique(kf_ids, return_inverse=True) + (self.pt_u, self.pt_inv)
        levels, self.level = np.unique(inv_sigma2, return_inverse=True)
        self.level = self.level.tolist()
        self.models = {}
        for robust in (False, True):
            models = []
            for w in levels.tolist():
                m = gtsam.noiseModel.Isotropic.Sigma(2, 1.0 / np.sqrt(w))
                if robust:
                    m = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(HUBER_DELTA), m)
                models.append(m)
            self.models[robust] = models
        self.cams = {k: gtsam.PinholeCameraCal3_S2(gtsam.Pose3(invert_pose(poses_cw[k])), self.cal) for k in fixed}


class _ArrayProblem:
    """What _solve_schur's passes share: the observations as arrays (no GTSAM objects)."""

    def __init__(self, poses_cw, fixed, kf_ids, pt_ids, uv, inv_sigma2, K):
        self.fixed, self.K = fixed, K
        self.kf_ids, self.pt_ids, self.uv_arr, self.inv_sigma2 = kf_ids, pt_ids, uv, inv_sigma2
        self.pt_u, self.pt_inv = np.unique(pt_ids, return_inverse=True)
        self.unique = np.unique(kf_ids, return_inverse=True) + (self.pt_u, self.pt_inv)


def _run_lm(graph, values, params, should_stop):
    """GTSAM's LM loop (NonlinearOptimizer::defaultOptimize) stepped from Python, so that
    should_stop is asked before every iteration (ORB-SLAM2's force-stop flag of g2o). Returns the
    values and the number of iterations done."""
    opt = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
    if should_stop is None:
        result = opt.optimize()
        return result, opt.iterations()
    new_error = opt.error()
    if new_error <= params.getErrorTol():
        return opt.values(), 0
    while not should_stop():
        current = new_error
        opt.iterate()
        new_error = opt.error()
        if (opt.iterations() >= params.getMaxIterations() or gtsam.checkConvergence(params, current, new_error)
                or not np.isfinite(current)):
            break
    return opt.values(), opt.iterations()


def _solve(prob: _Problem, poses_cw, points, use, robust, iterations, should_stop=None):
    """One LM run over the observations in `use`. Points with < 2 used observations are left out
    (they would make the system rank deficient); keyframes with no used observation likewise.
    Points are eliminated first, then the poses (the Schur-complement order of g2o's BlockSolver_6_3;
    on the recorded KITTI problems it is as fast as COLAMD's, within noise, and needs no COLAMD run).
    Returns new poses, new points, optimized point count, iterations done."""
    used_per_point = np.bincount(prob.pt_inv[use], minlength=len(prob.pt_u))
    sel = use & (used_per_point[prob.pt_inv] >= 2)
    if not sel.any():
        return dict(poses_cw), dict(points), 0, 0
    graph = gtsam.NonlinearFactorGraph()
    add = graph.add
    models, level, uv, l_keys, x_keys = prob.models[robust], prob.level, prob.uv, prob.l_keys, prob.x_keys
    cams, kf_list, cal = prob.cams, prob.kf_list, prob.cal
    Tri, Proj = gtsam.TriangulationFactorCal3_S2, gtsam.GenericProjectionFactorCal3_S2
    on_fixed = prob.on_fixed
    for j in np.flatnonzero(sel & on_fixed).tolist():
        add(Tri(cams[kf_list[j]], uv[j], models[level[j]], l_keys[j]))
    free_sel = np.flatnonzero(sel & ~on_fixed)
    for j in free_sel.tolist():
        add(Proj(uv[j], models[level[j]], x_keys[j], l_keys[j], cal))
    free_kfs = np.unique(prob.kf_ids[free_sel]).tolist()
    opt_pts = np.unique(prob.pt_ids[sel]).tolist()
    values = gtsam.Values()
    ordering = gtsam.Ordering()
    for p in opt_pts:
        key = (ord("l") << 56) | p
        values.insert(key, points[p])
        ordering.push_back(key)
    for k in free_kfs:
        key = (ord("x") << 56) | k
        values.insert(key, gtsam.Pose3(invert_pose(poses_cw[k])))
        ordering.push_back(key)
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(iterations)
    params.setOrdering(ordering)
    try:
        result, n_iter = _run_lm(graph, values, params, should_stop)
    except RuntimeError as exc:  # e.g. IndeterminantLinearSystemException on a free pose seeing one point
        raise OptimizationError(f"bundle_adjust: GTSAM could not solve the system ({exc})") from exc
    if n_iter == 0:  # stopped before the first iteration: the input as it was, not a round trip through Pose3
        return dict(poses_cw), dict(points), len(opt_pts), 0
    new_poses = dict(poses_cw)
    for k in free_kfs:
        new_poses[k] = invert_pose(result.atPose3((ord("x") << 56) | k).matrix())
    new_points = dict(points)
    for p in opt_pts:
        new_points[p] = np.asarray(result.atPoint3((ord("l") << 56) | p), dtype=np.float64)
    return new_poses, new_points, len(opt_pts), n_iter


def _solve_schur(prob: _Problem, poses_cw, points, use, robust, iterations, should_stop=None):
    """_solve's contract on optimize/schur_lm.py: the same observations, points and keyframes are
    left out (points with < 2 used observations, keyframes with no used observation); keyframes
    in `fixed` enter as constant cameras."""
    used_per_point = np.bincount(prob.pt_inv[use], minlength=len(prob.pt_u))
    sel = use & (used_per_point[prob.pt_inv] >= 2)
    if not sel.any():
        return dict(poses_cw), dict(points), 0, 0
    kf_u, kf_inv = prob.unique[0], prob.unique[1]
    cams, cam = np.unique(kf_inv[sel], return_inverse=True)
    pts_i, pt = np.unique(prob.pt_inv[sel], return_inverse=True)
    cam_ids = kf_u[cams].tolist()
    pt_ids = prob.pt_u[pts_i].tolist()
    T = np.stack([poses_cw[k] for k in cam_ids])
    X = np.stack([points[p] for p in pt_ids])
    free = np.array([k not in prob.fixed for k in cam_ids], bool)
    R, t, X, n_iter = schur_lm(T[:, :3, :3], T[:, :3, 3], X, free, cam, pt, prob.uv_arr[sel],
                               prob.inv_sigma2[sel], prob.K, iterations, HUBER_DELTA if robust else None,
                               should_stop)
    if n_iter == 0:
        return dict(poses_cw), dict(points), len(pt_ids), 0
    if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t)) and np.all(np.isfinite(X))):
        raise OptimizationError("bundle_adjust: the Schur LM solver ended on a non-finite state")
    new_poses = dict(poses_cw)
    for i in np.flatnonzero(free).tolist():
        Ti = np.eye(4)
        Ti[:3, :3], Ti[:3, 3] = R[i], t[i]
        new_poses[cam_ids[i]] = Ti
    new_points = dict(points)
    new_points.update(zip(pt_ids, X))
    return new_poses, new_points, len(pt_ids), n_iter


def bundle_adjust(poses: dict, fixed, points: dict, obs, K, iterations: int = LOCAL_BA_ITERATIONS,
                  robust: bool = True, second_pass_iterations: int = SECOND_PASS_ITERATIONS,
                  chi2_threshold: float = CHI2_MONO, should_stop: Callable[[], bool] | None = None,
                  solver: str = "gtsam") -> BAResult:
    """Bundle-adjust keyframes {kf_id: T_cw} and points {pt_id: xyz} from observations
    obs = (kf_ids (K,), pt_ids (K,), uv (K,2) undistorted pixels, inv_sigma2 (K,)).

    Keyframes in `fixed` hold the gauge (at least one is required; OptimizationError otherwise).
    Pass 1: `iterations` LM iterations, Huber (delta sqrt(5.991)) if robust. Then observations with
    chi2 > chi2_threshold or negative depth are outliers; if second_pass_iterations > 0 a second LM run
    without them and without the robust kernel follows (ORB-SLAM2 local BA; 0 gives global BA), and
    outliers are classified again at the end.
    should_stop (ORB-SLAM2's pbStopFlag): asked before every LM iteration; once it returns True the
    run ends with the result so far, the second pass is skipped, and BAResult.stopped is set.
    solver: "gtsam" (GTSAM's LM) or "schur" (g2o's LM as array code, optimize/schur_lm.py).
    """
    if solver not in SOLVERS:
        raise OptimizationError(f"bundle_adjust: solver must be one of {SOLVERS}, got {solver!r}")
    solve = _solve if solver == "gtsam" else _solve_schur
    fixed, kf_ids, pt_ids, uv, inv_sigma2, K = _check(poses, fixed, points, obs, K)
    kf_ids, pt_ids = kf_ids.astype(np.int64), pt_ids.astype(np.int64)
    if kf_ids.min() < 0 or pt_ids.min() < 0 or max(kf_ids.max(), pt_ids.max()) >= 1 << 56:
        raise OptimizationError("bundle_adjust: keyframe and point ids must be in [0, 2^56) (GTSAM symbol index)")
    poses_cw = {int(k): np.asarray(T, dtype=np.float64) for k, T in poses.items()}
    pts = {int(p): np.asarray(x, dtype=np.float64).reshape(3) for p, x in points.items()}
    fixed = {int(k) for k in fixed}
    prob = (_Problem if solver == "gtsam" else _ArrayProblem)(poses_cw, fixed, kf_ids, pt_ids, uv, inv_sigma2, K)
    stopped = False
    if should_stop is not None:
        asked = should_stop

        def should_stop():  # remember that it said stop, so that the second pass is skipped
            nonlocal stopped
            stopped = stopped or bool(asked())
            return stopped

    chi2_0, _ = observation_chi2(poses_cw, pts, kf_ids, pt_ids, uv, inv_sigma2, K, prob.unique)
    use = np.ones(len(kf_ids), dtype=bool)
    poses_cw, pts, n_opt, n_iter = solve(prob, poses_cw, pts, use, robust, iterations, should_stop)
    chi2, depth = observation_chi2(poses_cw, pts, kf_ids, pt_ids, uv, inv_sigma2, K, prob.unique)
    outlier = (chi2 > chi2_threshold) | (depth <= 0)
    if second_pass_iterations > 0 and not (should_stop is not None and should_stop()):  # ORB-SLAM2's bDoMore
        poses_cw, pts, n_opt2, n_iter2 = solve(prob, poses_cw, pts, ~outlier, False, second_pass_iterations,
                                                should_stop)
        chi2, depth = observation_chi2(poses_cw, pts, kf_ids, pt_ids, uv, inv_sigma2, K, prob.unique)
        outlier = (chi2 > chi2_threshold) | (depth <= 0)
        n_opt = max(n_opt, n_opt2)
        n_iter += n_iter2
    initial = float(chi2_0[~outlier].sum())
    final = float(chi2[~outlier].sum())
    return BAResult(poses_cw, pts, outlier, initial, final, n_opt, n_iter, stopped)
