"""Bundle adjustment of keyframe poses and map points on GTSAM, as ORB-SLAM2
Optimizer::LocalBundleAdjustment (robust pass, outlier marking, clean second pass) and
Optimizer::GlobalBundleAdjustemnt (second_pass_iterations=0).

Free keyframes are gtsam.Pose3 variables holding T_wc (GTSAM's camera-in-world convention) and observe
points through GenericProjectionFactorCal3_S2; fixed keyframes are not variables at all: their
observations are TriangulationFactorCal3_S2 on the point alone, with the camera held constant.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from hetslam.errors import OptimizationError
from hetslam.geometry.poses import invert_pose
from hetslam.optimize.robust import CHI2_MONO, HUBER_DELTA

LOCAL_BA_ITERATIONS = 5        # ORB-SLAM2 LocalBundleAdjustment: optimize(5) ...
SECOND_PASS_ITERATIONS = 10    # ... then optimize(10) without outliers and without the robust kernel


@dataclass(frozen=True)
class BAResult:
    """poses {kf_id: T_cw} (all input keyframes; fixed ones unchanged), points {pt_id: xyz} (all input
    points; those with fewer than 2 usable observations unchanged), outlier_obs (K,) bool: chi2 > 5.991
    or negative depth at the end. initial_chi2 / final_chi2: sum of chi2 over the final non-outlier
    observations before and after; n_optimized_points: points that were variables."""

    poses: dict
    points: dict
    outlier_obs: np.ndarray
    initial_chi2: float
    final_chi2: float
    n_optimized_points: int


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


def observation_chi2(poses_cw: dict, points: dict, kf_ids, pt_ids, uv, inv_sigma2, K):
    """chi2 (K,) and depth (K,) of every observation under the given poses and points (vectorized)."""
    kf_u, kf_inv = np.unique(kf_ids, return_inverse=True)
    pt_u, pt_inv = np.unique(pt_ids, return_inverse=True)
    T = np.stack([poses_cw[int(k)] for k in kf_u])[kf_inv]
    R, t = T[:, :3, :3], T[:, :3, 3]
    X = np.stack([points[int(p)] for p in pt_u])[pt_inv]
    Pc = np.einsum("kij,kj->ki", R, X) + t
    z = Pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        u = K[0, 0] * Pc[:, 0] / z + K[0, 2]
        v = K[1, 1] * Pc[:, 1] / z + K[1, 2]
        chi2 = inv_sigma2 * ((u - uv[:, 0]) ** 2 + (v - uv[:, 1]) ** 2)
    chi2[~np.isfinite(chi2)] = np.inf
    return chi2, z


class _NoiseModels:
    """One GTSAM noise model per distinct inv_sigma2 (pyramid level) and robustness, built once."""

    def __init__(self):
        self._cache = {}

    def get(self, inv_sigma2: float, robust: bool):
        key = (inv_sigma2, robust)
        model = self._cache.get(key)
        if model is None:
            model = gtsam.noiseModel.Isotropic.Sigma(2, 1.0 / np.sqrt(inv_sigma2))
            if robust:
                model = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(HUBER_DELTA), model)
            self._cache[key] = model
        return model


def _solve(poses_cw, fixed, points, kf_ids, pt_ids, uv, inv_sigma2, K, use, robust, iterations, noise):
    """One LM run over the observations in `use`. Points with < 2 used observations are left out
    (they would make the system rank deficient); keyframes with no used observation likewise."""
    used_pt, counts = np.unique(pt_ids[use], return_counts=True)
    solvable = set(used_pt[counts >= 2].tolist())
    cal = gtsam.Cal3_S2(K[0, 0], K[1, 1], K[0, 1], K[0, 2], K[1, 2])
    fixed_cams = {}
    graph = gtsam.NonlinearFactorGraph()
    free_kfs, opt_pts = set(), set()
    # gtsam.symbol(c, j) is (ord(c) << 56) | j: compute the keys for all observations at once.
    x_keys = ((ord("x") << 56) | kf_ids.astype(np.int64)).tolist()
    l_keys = ((ord("l") << 56) | pt_ids.astype(np.int64)).tolist()
    kf_list, pt_list, w_list = kf_ids.tolist(), pt_ids.tolist(), inv_sigma2.tolist()
    for j in np.flatnonzero(use).tolist():
        p = pt_list[j]
        if p not in solvable:
            continue
        k = kf_list[j]
        model = noise.get(w_list[j], robust)
        if k in fixed:
            cam = fixed_cams.get(k)
            if cam is None:
                cam = fixed_cams[k] = gtsam.PinholeCameraCal3_S2(gtsam.Pose3(invert_pose(poses_cw[k])), cal)
            graph.add(gtsam.TriangulationFactorCal3_S2(cam, uv[j], model, l_keys[j]))
        else:
            graph.add(gtsam.GenericProjectionFactorCal3_S2(uv[j], model, x_keys[j], l_keys[j], cal))
            free_kfs.add(k)
        opt_pts.add(p)
    if graph.size() == 0:
        return dict(poses_cw), dict(points), 0
    values = gtsam.Values()
    for k in free_kfs:
        values.insert(gtsam.symbol("x", k), gtsam.Pose3(invert_pose(poses_cw[k])))
    for p in opt_pts:
        values.insert(gtsam.symbol("l", p), np.asarray(points[p], dtype=np.float64))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(iterations)
    try:
        result = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
    except RuntimeError as exc:  # e.g. IndeterminantLinearSystemException on a free pose seeing one point
        raise OptimizationError(f"bundle_adjust: GTSAM could not solve the system ({exc})") from exc
    new_poses = dict(poses_cw)
    for k in free_kfs:
        new_poses[k] = invert_pose(result.atPose3(gtsam.symbol("x", k)).matrix())
    new_points = dict(points)
    for p in opt_pts:
        new_points[p] = np.asarray(result.atPoint3(gtsam.symbol("l", p)), dtype=np.float64)
    return new_poses, new_points, len(opt_pts)


def bundle_adjust(poses: dict, fixed, points: dict, obs, K, iterations: int = LOCAL_BA_ITERATIONS,
                  robust: bool = True, second_pass_iterations: int = SECOND_PASS_ITERATIONS,
                  chi2_threshold: float = CHI2_MONO) -> BAResult:
    """Bundle-adjust keyframes {kf_id: T_cw} and points {pt_id: xyz} from observations
    obs = (kf_ids (K,), pt_ids (K,), uv (K,2) undistorted pixels, inv_sigma2 (K,)).

    Keyframes in `fixed` hold the gauge (at least one is required; OptimizationError otherwise).
    Pass 1: `iterations` LM iterations, Huber (delta sqrt(5.991)) if robust. Then observations with
    chi2 > chi2_threshold or negative depth are outliers; if second_pass_iterations > 0 a second LM run
    without them and without the robust kernel follows (ORB-SLAM2 local BA; 0 gives global BA), and
    outliers are classified again at the end.
    """
    fixed, kf_ids, pt_ids, uv, inv_sigma2, K = _check(poses, fixed, points, obs, K)
    kf_ids, pt_ids = kf_ids.astype(np.int64), pt_ids.astype(np.int64)
    if kf_ids.min() < 0 or pt_ids.min() < 0 or max(kf_ids.max(), pt_ids.max()) >= 1 << 56:
        raise OptimizationError("bundle_adjust: keyframe and point ids must be in [0, 2^56) (GTSAM symbol index)")
    poses_cw = {int(k): np.asarray(T, dtype=np.float64) for k, T in poses.items()}
    pts = {int(p): np.asarray(x, dtype=np.float64).reshape(3) for p, x in points.items()}
    fixed = {int(k) for k in fixed}
    noise = _NoiseModels()

    chi2_0, _ = observation_chi2(poses_cw, pts, kf_ids, pt_ids, uv, inv_sigma2, K)
    use = np.ones(len(kf_ids), dtype=bool)
    poses_cw, pts, n_opt = _solve(poses_cw, fixed, pts, kf_ids, pt_ids, uv, inv_sigma2, K, use, robust,
                                  iterations, noise)
    chi2, depth = observation_chi2(poses_cw, pts, kf_ids, pt_ids, uv, inv_sigma2, K)
    outlier = (chi2 > chi2_threshold) | (depth <= 0)
    if second_pass_iterations > 0:
        poses_cw, pts, n_opt2 = _solve(poses_cw, fixed, pts, kf_ids, pt_ids, uv, inv_sigma2, K, ~outlier, False,
                                       second_pass_iterations, noise)
        chi2, depth = observation_chi2(poses_cw, pts, kf_ids, pt_ids, uv, inv_sigma2, K)
        outlier = (chi2 > chi2_threshold) | (depth <= 0)
        n_opt = max(n_opt, n_opt2)
    initial = float(chi2_0[~outlier].sum())
    final = float(chi2[~outlier].sum())
    return BAResult(poses_cw, pts, outlier, initial, final, n_opt)
