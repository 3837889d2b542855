"""optimize/schur_lm.py: the analytic Jacobians and the Schur-complement step against a dense
finite-difference system, g2o's damping rule, and bundle_adjust(solver="schur") against the GTSAM
path on the synthetic scenes of test_optimize_bundle.py."""

import numpy as np
import pytest

from geometry_scenes import K_TUM1
from hetslam.errors import OptimizationError
from hetslam.geometry import invert_pose, rotation_angle_deg
from hetslam.optimize import bundle_adjust
from hetslam.optimize import schur_lm as sl
from hetslam.optimize.robust import HUBER_DELTA
from test_optimize_bundle import ba_scene, perturb


def small_problem(seed=0, n_pts=25):
    """3 cameras (the first fixed), points seen by all, arrays as schur_lm takes them (sorted by camera),
    perturbed away from the solution so that residuals and gradients are not zero."""
    poses, pts, obs, _ = ba_scene(n_kf=3, n_pts=n_pts, seed=seed, outlier_ratio=0.1)
    p0, x0 = perturb(poses, pts, {10}, np.random.default_rng(seed + 1))
    kf_ids, pt_ids, uv, w = obs
    cams = sorted(p0)
    pids = sorted(x0)
    cam = np.searchsorted(cams, kf_ids)
    pt = np.searchsorted(pids, pt_ids)
    order = np.argsort(cam, kind="stable")
    T = np.stack([p0[k] for k in cams])
    X = np.stack([x0[p] for p in pids])
    info = np.linspace(0.5, 1.5, len(cam))  # unequal weights, as the pyramid levels give
    free = np.array([k != 10 for k in cams])
    return T[:, :3, :3].copy(), T[:, :3, 3].copy(), X, free, cam[order], pt[order], uv[order], info[order]


def residual_vector(R, t, X, cam, pt, uv, K):
    Pc = np.einsum("mij,mj->mi", R[cam], X[pt]) + t[cam]
    proj = np.stack([K[0, 0] * Pc[:, 0] / Pc[:, 2] + K[0, 2], K[1, 1] * Pc[:, 1] / Pc[:, 2] + K[1, 2]], 1)
    return (proj - uv).reshape(-1)


def numeric_jacobian(R, t, X, free, cam, pt, uv, K, h=1e-6):
    """d residuals / d (free camera left perturbations (omega, upsilon), points), by central differences."""
    fi = np.flatnonzero(free)
    cols = []
    for i in fi:
        for j in range(6):
            out = []
            for sgn in (1.0, -1.0):
                dR, dt = sl.se3_exp(sgn * h * np.eye(6)[j][None])
                R2, t2 = R.copy(), t.copy()
                R2[i] = dR[0] @ R[i]
                t2[i] = dR[0] @ t[i] + dt[0]
                out.append(residual_vector(R2, t2, X, cam, pt, uv, K))
            cols.append((out[0] - out[1]) / (2 * h))
    for p in range(len(X)):
        for j in range(3):
            Xp, Xm = X.copy(), X.copy()
            Xp[p, j] += h
            Xm[p, j] -= h
            cols.append((residual_vector(R, t, Xp, cam, pt, uv, K) - residual_vector(R, t, Xm, cam, pt, uv, K)) / (2 * h))
    return np.stack(cols, 1)


@pytest.mark.parametrize("delta", [None, HUBER_DELTA])
def test_schur_step_equals_the_dense_damped_gauss_newton_step(delta):
    R, t, X, free, cam, pt, uv, info = small_problem()
    st = sl.schur_structure(cam, pt, free, len(X))
    ne, cost = sl.linearize(R, t, X, st, np.ascontiguousarray(uv.T), info, K_TUM1, delta)
    e = residual_vector(R, t, X, cam, pt, uv, K_TUM1).reshape(-1, 2)
    chi2 = info * (e ** 2).sum(1)
    rho, w = sl.robust_cost(chi2, delta)
    assert cost == pytest.approx(rho, rel=1e-12)
    if delta is not None:
        assert (w < 1).any()  # the scene's outliers are beyond the kernel's delta
    J = numeric_jacobian(R, t, X, free, cam, pt, uv, K_TUM1)
    omega = np.repeat(info * w, 2)
    H = J.T @ (omega[:, None] * J)
    b = -J.T @ (omega * e.reshape(-1))
    nf = 6 * int(free.sum())
    np.testing.assert_allclose(ne.bc.reshape(-1), b[:nf], rtol=1e-5, atol=1e-6 * np.abs(b).max())
    np.testing.assert_allclose(ne.bp.reshape(-1), b[nf:], rtol=1e-5, atol=1e-6 * np.abs(b).max())
    for k in range(int(free.sum())):
        np.testing.assert_allclose(ne.Hcc[k], H[6 * k:6 * k + 6, 6 * k:6 * k + 6], rtol=1e-5,
                                   atol=1e-6 * np.abs(H).max())
    for p in range(len(X)):
        np.testing.assert_allclose(ne.V[p], H[nf + 3 * p:nf + 3 * p + 3, nf + 3 * p:nf + 3 * p + 3], rtol=1e-5,
                                   atol=1e-6 * np.abs(H).max())
    lam = 1e-3 * np.abs(np.diag(H)).max()
    dense = np.linalg.solve(H + lam * np.eye(len(H)), b)
    dc, dp = sl.solve_damped(ne, lam)
    np.testing.assert_allclose(np.concatenate([dc.reshape(-1), dp.reshape(-1)]), dense, rtol=1e-5,
                               atol=1e-6 * np.abs(dense).max())


def test_se3_exp_is_the_matrix_exponential():
    from scipy.linalg import expm

    rng = np.random.default_rng(3)
    d = np.vstack([rng.normal(0, 0.5, (4, 6)), 1e-7 * rng.normal(size=(2, 6))])  # the small-angle branch too
    R, t = sl.se3_exp(d)
    for i in range(len(d)):
        xi = np.zeros((4, 4))
        xi[:3, :3] = sl.so3_hat(d[i:i + 1, :3])[0]
        xi[:3, 3] = d[i, 3:]
        E = expm(xi)
        np.testing.assert_allclose(R[i], E[:3, :3], atol=1e-12)
        np.testing.assert_allclose(t[i], E[:3, 3], atol=1e-12)


def test_cholesky_sym3_inverts_and_refuses_indefinite_blocks():
    rng = np.random.default_rng(4)
    A = rng.normal(size=(50, 3, 3))
    A = A @ A.transpose(0, 2, 1) + 0.1 * np.eye(3)
    m00, m10, m11, m20, m21, m22 = sl.cholesky_sym3(A)
    z = np.zeros_like(m00)
    M = np.stack([np.stack([m00, z, z], 1), np.stack([m10, m11, z], 1), np.stack([m20, m21, m22], 1)], 1)
    np.testing.assert_allclose(M.transpose(0, 2, 1) @ M @ A, np.broadcast_to(np.eye(3), A.shape), atol=1e-9)
    A[7] = -A[7]
    assert sl.cholesky_sym3(A) is None


def test_lm_lowers_the_cost_and_keeps_fixed_cameras_and_rotations():
    R, t, X, free, cam, pt, uv, info = small_problem(seed=2)
    st = sl.schur_structure(cam, pt, free, len(X))
    uv_t = np.ascontiguousarray(uv.T)
    c0 = sl._cost(R, t, X, st, uv_t, info, K_TUM1, HUBER_DELTA)
    R1, t1, X1, n = sl.schur_lm(R, t, X, free, cam, pt, uv, info, K_TUM1, 5, HUBER_DELTA)
    assert n == 5
    c1 = sl._cost(R1, t1, X1, st, uv_t, info, K_TUM1, HUBER_DELTA)
    assert c1 < 0.5 * c0  # the robust cost, its 10 % outliers included
    np.testing.assert_array_equal(R1[~free], R[~free])  # the fixed camera is a constant
    np.testing.assert_array_equal(t1[~free], t[~free])
    for Ri in R1:  # rotations stay rotations
        np.testing.assert_allclose(Ri @ Ri.T, np.eye(3), atol=1e-12)
    # the observations in any order: the same result (schur_lm sorts them by camera itself)
    perm = np.random.default_rng(0).permutation(len(cam))
    R2, t2, X2, _ = sl.schur_lm(R, t, X, free, cam[perm], pt[perm], uv[perm], info[perm], K_TUM1, 5, HUBER_DELTA)
    np.testing.assert_allclose(t2, t1, atol=1e-10)
    np.testing.assert_allclose(X2, X1, atol=1e-9)


def test_a_point_seen_twice_by_one_camera_adds_both_blocks():
    """A camera observing a point twice (not in ORB-SLAM2's maps, allowed by the arrays): the two W
    blocks add up in Z (the bincount path), as the dense system says."""
    R, t, X, free, cam, pt, uv, info = small_problem(seed=5, n_pts=8)
    j = np.flatnonzero(free[cam])[0]
    cam, pt = np.insert(cam, j, cam[j]), np.insert(pt, j, pt[j])
    uv, info = np.insert(uv, j, uv[j] + 1.0, axis=0), np.insert(info, j, 1.0)
    st = sl.schur_structure(cam, pt, free, len(X))
    assert not st.z_unique
    ne, _ = sl.linearize(R, t, X, st, np.ascontiguousarray(uv.T), info, K_TUM1, None)
    J = numeric_jacobian(R, t, X, free, cam, pt, uv, K_TUM1)
    e = residual_vector(R, t, X, cam, pt, uv, K_TUM1)
    omega = np.repeat(info, 2)
    H, b = J.T @ (omega[:, None] * J), -J.T @ (omega * e)
    lam = 1e-2 * np.abs(np.diag(H)).max()
    dc, dp = sl.solve_damped(ne, lam)
    dense = np.linalg.solve(H + lam * np.eye(len(H)), b)
    np.testing.assert_allclose(np.concatenate([dc.reshape(-1), dp.reshape(-1)]), dense, rtol=1e-5,
                               atol=1e-6 * np.abs(dense).max())


def test_schur_is_as_close_to_the_truth_as_gtsam_on_a_local_ba():
    """Both LMs run 5 robust + 10 clean iterations from the same start but damp differently (GTSAM:
    lambda 1e-5, x10 / /10, stops once the relative decrease is below 1e-5; g2o: lambda from the
    Hessian diagonal, the rho rule, all iterations), so borderline observations (chi2 near 5.991) can
    be classified differently after the robust pass and their points then end elsewhere. What must
    hold: every true outlier flagged by both, no more false flags than GTSAM's, poses as close to the
    truth (within 10 % + 0.5 mm) and within 2 mm / 0.01 deg of GTSAM's (errors are ~1 cm), points as
    close in the median."""
    poses, pts, obs, out = ba_scene(seed=1)
    fixed = {10, 11}
    p0, x0 = perturb(poses, pts, fixed, np.random.default_rng(2))
    a = bundle_adjust(p0, fixed, x0, obs, K_TUM1, solver="gtsam")
    b = bundle_adjust(p0, fixed, x0, obs, K_TUM1, solver="schur")
    assert b.iterations == 15  # g2o runs its iterations: 5, then 10 (GTSAM stops once converged)
    assert a.outlier_obs[out].all() and b.outlier_obs[out].all()
    assert b.outlier_obs[~out].sum() <= a.outlier_obs[~out].sum()
    assert (a.outlier_obs != b.outlier_obs).mean() < 0.01

    def centre_err(res, k):
        return np.linalg.norm(invert_pose(res.poses[k])[:3, 3] - invert_pose(poses[k])[:3, 3])

    for k in poses:
        assert centre_err(b, k) <= 1.1 * centre_err(a, k) + 5e-4
        assert np.linalg.norm(invert_pose(a.poses[k])[:3, 3] - invert_pose(b.poses[k])[:3, 3]) < 2e-3
        assert rotation_angle_deg(a.poses[k][:3, :3] @ b.poses[k][:3, :3].T) < 0.01
    med = {n: np.median([np.linalg.norm(r.points[p] - pts[p]) for p in pts]) for n, r in (("a", a), ("b", b))}
    assert med["b"] <= 1.05 * med["a"]


@pytest.mark.parametrize("solver", ["gtsam", "schur"])
def test_a_keyframe_without_used_observations_keeps_its_pose(solver):
    """Keyframe 14 sees only points nobody else sees (one observation each): those points are left
    out, so 14 has no used observation and is no variable; the rest is optimized."""
    poses, pts, obs, _ = ba_scene(n_kf=4, n_pts=60, seed=9, outlier_ratio=0.0)
    kf_ids, pt_ids, uv, w = obs
    poses = dict(poses)
    poses[14] = poses[13].copy()
    pts = dict(pts)
    lonely = {200000 + i: np.array([0.1 * i, 0.0, 6.0]) for i in range(3)}
    pts.update(lonely)
    obs = (np.append(kf_ids, [14, 14, 14]), np.append(pt_ids, list(lonely)),
           np.vstack([uv, [[300.0, 200.0], [310.0, 200.0], [320.0, 200.0]]]), np.append(w, [1.0, 1.0, 1.0]))
    p0, x0 = perturb(poses, pts, {10, 11}, np.random.default_rng(10))
    res = bundle_adjust(p0, {10, 11}, x0, obs, K_TUM1, solver=solver)
    np.testing.assert_array_equal(res.poses[14], p0[14])
    for p in lonely:
        np.testing.assert_array_equal(res.points[p], x0[p])
    assert np.linalg.norm(res.poses[12][:3, 3] - poses[12][:3, 3]) < 0.03  # the others did move to the solution
    assert res.n_optimized_points == 60


def test_unknown_solver_is_named():
    poses, pts, obs, _ = ba_scene(n_kf=2, n_pts=20, seed=8)
    with pytest.raises(OptimizationError, match="solver"):
        bundle_adjust(poses, {10}, pts, obs, K_TUM1, solver="ceres")


def test_the_run_options_default_to_the_local_mappers_solver():
    from hetslam.mapping.local_mapper import LocalMapper
    from hetslam.optimize.bundle import LOCAL_BA_SOLVER
    from hetslam.system.components import DEFAULTS

    assert DEFAULTS.ba_solver == LOCAL_BA_SOLVER
    assert LocalMapper.__init__.__defaults__[-1] == LOCAL_BA_SOLVER
    with pytest.raises(ValueError, match="ba_solver"):
        LocalMapper(None, None, lambda m: None, ba_solver="ceres")
