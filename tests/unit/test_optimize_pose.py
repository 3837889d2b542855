import gtsam
import numpy as np
import pytest

from hetslam.errors import OptimizationError
from hetslam.geometry import invert_pose, make_pose, rotation_angle_deg, so3_exp
from geometry_scenes import IMAGE_SIZE, K_TUM1
from hetslam.optimize import optimize_pose
from hetslam.optimize.pose import projection_residuals
from hetslam.optimize.robust import huber_residuals


def frame_scene(m=400, noise=1.0, outlier_ratio=0.2, seed=0):
    rng = np.random.default_rng(seed)
    T_cw = make_pose(so3_exp([0.1, -0.2, 0.05]), [0.3, 0.1, -0.5])
    T_wc = invert_pose(T_cw)
    uv0 = rng.uniform([0, 0], IMAGE_SIZE, size=(m, 2))
    rays = np.column_stack([(uv0 - K_TUM1[:2, 2]) / np.diag(K_TUM1)[:2], np.ones(m)])
    Xw = (rays * rng.uniform(2, 10, size=(m, 1))) @ T_wc[:3, :3].T + T_wc[:3, 3]
    level = rng.integers(0, 3, size=m)
    sigma = 1.2 ** level
    uv = uv0 + rng.normal(0, 1, size=(m, 2)) * (noise * sigma)[:, None]
    out = rng.random(m) < outlier_ratio
    uv[out] += rng.uniform(10, 50, size=(int(out.sum()), 2)) * rng.choice([-1, 1], size=(int(out.sum()), 2))
    return T_cw, Xw, uv, 1.0 / sigma**2, out


def pose_error(T, T_true):
    return rotation_angle_deg(T[:3, :3] @ T_true[:3, :3].T), np.linalg.norm(invert_pose(T)[:3, 3] - invert_pose(T_true)[:3, 3])


def test_perturbed_pose_with_outliers_converges_and_flags_them():
    T_cw, Xw, uv, w, out = frame_scene(seed=1)
    T0 = T_cw @ make_pose(so3_exp([0.02, -0.03, 0.01]), [0.1, -0.05, 0.08])
    assert pose_error(T0, T_cw)[0] > 1.0
    T, outlier, n_in = optimize_pose(T0, Xw, uv, w, K_TUM1)
    rot, trans = pose_error(T, T_cw)
    assert rot < 0.05 and trans < 0.01
    assert outlier[out].all()
    assert outlier[~out].mean() < 0.1  # chi2 > 5.991 rejects ~5 % of true inliers by design
    assert n_in == int((~outlier).sum())


def test_outlier_mask_is_re_evaluated():
    T_cw, Xw, uv, w, out = frame_scene(seed=2, outlier_ratio=0.1)
    # a bad starting mask: all true outliers in, all but 50 true inliers out
    wrong = ~out
    wrong[np.flatnonzero(~out)[:50]] = False
    T, outlier, _ = optimize_pose(T_cw, Xw, uv, w, K_TUM1, outlier=wrong)
    assert pose_error(T, T_cw)[0] < 0.1
    assert outlier[out].all() and outlier[~out].mean() < 0.1


def test_gtsam_convention_matches_generic_projection_factor():
    """Our vectorized residual (variable T_wc) equals GTSAM's own projection factor error."""
    T_cw, Xw, uv, w, _ = frame_scene(m=20, seed=3)
    T_wc = invert_pose(T_cw)
    e, _ = projection_residuals(T_wc, Xw, uv, np.ones(20), K_TUM1, robust=False, want_jacobian=False)
    cal = gtsam.Cal3_S2(K_TUM1[0, 0], K_TUM1[1, 1], 0.0, K_TUM1[0, 2], K_TUM1[1, 2])
    values = gtsam.Values()
    values.insert(gtsam.symbol("x", 0), gtsam.Pose3(T_wc))
    noise = gtsam.noiseModel.Unit.Create(2)
    for i in range(20):
        values.insert(gtsam.symbol("l", i), Xw[i])
        f = gtsam.GenericProjectionFactorCal3_S2(uv[i], noise, gtsam.symbol("x", 0), gtsam.symbol("l", i), cal)
        np.testing.assert_allclose(f.unwhitenedError(values), e[[i, 20 + i]], atol=1e-9)  # u rows, then v rows


@pytest.mark.parametrize("robust", [False, True])
def test_jacobian_matches_numerical_derivative_on_gtsam_retract(robust):
    T_cw, Xw, uv, w, _ = frame_scene(m=30, seed=4, outlier_ratio=0.3)
    T_wc = invert_pose(T_cw) @ make_pose(so3_exp([0.01, 0.0, -0.01]), [0.02, 0.0, 0.01])
    sw = np.sqrt(w)
    e0, J = projection_residuals(T_wc, Xw, uv, sw, K_TUM1, robust, True)
    Jn = np.zeros_like(J)
    h = 1e-7
    for k in range(6):
        d = np.zeros(6)
        d[k] = h
        ep, _ = projection_residuals(gtsam.Pose3(T_wc).retract(d).matrix(), Xw, uv, sw, K_TUM1, robust, False)
        em, _ = projection_residuals(gtsam.Pose3(T_wc).retract(-d).matrix(), Xw, uv, sw, K_TUM1, robust, False)
        Jn[:, k] = (ep - em) / (2 * h)
    np.testing.assert_allclose(J, Jn, rtol=1e-5, atol=1e-4)


def test_huber_residual_norm_is_twice_the_huber_loss():
    e = np.array([[0.5, 0.5], [3.0, 4.0], [-10.0, 0.0]])
    r, _ = huber_residuals(e, None, delta=2.0)
    n = np.linalg.norm(e, axis=1)
    loss = np.where(n <= 2.0, 0.5 * n**2, 2.0 * n - 2.0)
    np.testing.assert_allclose(0.5 * np.sum(r**2, axis=1), loss)
    np.testing.assert_allclose(r[0], e[0])


def test_few_points_return_input_pose():
    T_cw, Xw, uv, w, _ = frame_scene(m=2, seed=5)
    T, outlier, n = optimize_pose(T_cw, Xw, uv, w, K_TUM1)
    np.testing.assert_array_equal(T, T_cw)
    assert n == 0 and outlier.shape == (2,)


def test_bad_input_is_named():
    T_cw, Xw, uv, w, _ = frame_scene(m=10, seed=6)
    with pytest.raises(OptimizationError, match="uv"):
        optimize_pose(T_cw, Xw, uv[:5], w, K_TUM1)
    with pytest.raises(OptimizationError, match="outlier mask"):
        optimize_pose(T_cw, Xw, uv, w, K_TUM1, outlier=np.zeros(3, bool))
    with pytest.raises(OptimizationError, match="inv_sigma2 positive"):
        optimize_pose(T_cw, Xw, uv, -w, K_TUM1)


K_KITTI = np.array([[707.1, 0.0, 601.9], [0.0, 707.1, 183.1], [0.0, 0.0, 1.0]])


def initial_map_scene(m, seed):
    """Points as a fresh monocular map holds them (median depth ~1, ORB-SLAM2's initial scale) seen
    by a 1226x370 camera at the identity pose, pixels with the noise of their pyramid level."""
    rng = np.random.default_rng(seed)
    uv0 = rng.uniform([0, 0], [1226, 370], size=(m, 2))
    rays = np.column_stack([(uv0 - K_KITTI[:2, 2]) / np.diag(K_KITTI)[:2], np.ones(m)])
    Xw = rays * rng.uniform(0.5, 3.0, size=(m, 1))
    sigma = 1.2 ** rng.integers(0, 4, size=m)
    uv = uv0 + rng.normal(0, 1, size=(m, 2)) * sigma[:, None]
    return np.eye(4), Xw, uv, 1.0 / sigma**2


@pytest.mark.parametrize("seed", [1, 2])
def test_a_start_far_off_on_a_fresh_map_converges(seed):
    """The frame after a small-baseline initialization while the car turns starts ~3 degrees and 6 %
    of the map's depth off (KITTI 07 started at frame 24: 52 px median). GTSAM's LM, whose damping
    starts at 1e-5 and gives up at 1e5, below this Hessian's ~1e7 diagonal, returned that start
    unmoved with every point an outlier (here too: 3.0 deg, 0 inliers); with g2o's schedule (ORB-SLAM2's,
    GTSAM's non-fixed lambda factor, no cap below the Hessian's scale) it converges."""
    T_cw, Xw, uv, w = initial_map_scene(90, seed)
    T0 = make_pose(so3_exp([0.0, np.radians(3.0), 0.0]), [0.0, 0.0, 0.06]) @ T_cw
    T, outlier, n_in = optimize_pose(T0, Xw, uv, w, K_KITTI)
    rot, trans = pose_error(T, T_cw)
    assert rot < 0.1 and trans < 0.005, (rot, trans)
    assert n_in >= 0.9 * len(Xw)


def _residuals_by_huber_residuals(T_wc, P, uv, sqrt_w, K, robust):
    """The plain formulation: pinhole residual and Jacobian, then huber_residuals on the rows beyond delta."""
    pc = (P - T_wc[:3, 3]) @ T_wc[:3, :3]
    x, y, z = pc[:, 0], pc[:, 1], pc[:, 2]
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    e = np.column_stack([(fx * x / z + cx - uv[:, 0]) * sqrt_w, (fy * y / z + cy - uv[:, 1]) * sqrt_w])
    a_u = np.column_stack([fx / z, np.zeros_like(z), -fx * x / z**2]) * sqrt_w[:, None]
    a_v = np.column_stack([np.zeros_like(z), fy / z, -fy * y / z**2]) * sqrt_w[:, None]
    Ju = np.column_stack([np.cross(a_u, pc), -a_u])
    Jv = np.column_stack([np.cross(a_v, pc), -a_v])
    if robust:
        e, (Ju, Jv) = huber_residuals(e, (Ju, Jv))
    return np.concatenate([e[:, 0], e[:, 1]]), np.vstack([Ju, Jv])


@pytest.mark.parametrize("robust", [False, True])
def test_residuals_equal_the_huber_residuals_formulation(robust):
    """The LM callback (per-run constants, cached projection, Huber in the Jacobian's layout) gives the
    residuals and Jacobian of pinhole + huber_residuals; the error-only call at the same pose first,
    as GTSAM makes it, does not change the Jacobian call's result."""
    T_cw, Xw, uv, w, out = frame_scene(m=200, seed=7, outlier_ratio=0.3)
    T_wc = invert_pose(T_cw) @ make_pose(so3_exp([0.01, 0.0, -0.01]), [0.02, 0.0, 0.01])
    sw = np.sqrt(w)
    e_ref, J_ref = _residuals_by_huber_residuals(T_wc, Xw, uv, sw, K_TUM1, robust)
    e1, J1 = projection_residuals(T_wc, Xw, uv, sw, K_TUM1, robust, True)
    from hetslam.optimize.pose import _RoundResiduals
    f = _RoundResiduals(Xw, uv, sw, K_TUM1, robust)
    e2, none = f(T_wc, False)
    e3, J3 = f(T_wc, True)
    assert none is None
    np.testing.assert_allclose(e1, e_ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(J1, J_ref, rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(e2, e1)
    np.testing.assert_array_equal(e3, e1)
    np.testing.assert_array_equal(J3, J1)
    if robust:  # the scene's outliers are beyond delta: the kernel changed their rows
        assert np.abs(e1 - _residuals_by_huber_residuals(T_wc, Xw, uv, sw, K_TUM1, False)[0]).max() > 1.0
