import numpy as np
import pytest

from hetslam.errors import DegenerateGeometryError
from hetslam.geometry import invert_pose, make_pose, rotation_angle_deg, sim3_horn, sim3_ransac, so3_exp, solve_pnp_ransac
from geometry_scenes import IMAGE_SIZE, K_TUM1, project


def scene_in_view(rng, T_cw, n):
    """World points that land inside the image of camera T_cw at 2-8 m."""
    uv = rng.uniform([0, 0], IMAGE_SIZE, size=(n, 2))
    rays = np.column_stack([(uv[:, 0] - K_TUM1[0, 2]) / K_TUM1[0, 0], (uv[:, 1] - K_TUM1[1, 2]) / K_TUM1[1, 1],
                            np.ones(n)])
    Xc = rays * rng.uniform(2.0, 8.0, size=(n, 1))
    T_wc = invert_pose(T_cw)
    return Xc @ T_wc[:3, :3].T + T_wc[:3, 3], uv


def test_pnp_recovers_pose_and_flags_outliers():
    rng = np.random.default_rng(21)
    T_cw = make_pose(so3_exp([0.1, -0.3, 0.05]), [0.4, -0.2, 1.5])
    Xw, uv = scene_in_view(rng, T_cw, 300)
    uv_noisy = uv + rng.normal(0, 0.7, size=uv.shape)
    out = rng.random(300) < 0.3
    uv_noisy[out] = rng.uniform([0, 0], IMAGE_SIZE, size=(int(out.sum()), 2))
    T_est, inliers = solve_pnp_ransac(Xw, uv_noisy, K_TUM1, seed=0)
    assert rotation_angle_deg(T_est[:3, :3] @ T_cw[:3, :3].T) < 0.3
    assert np.linalg.norm(T_est[:3, 3] - T_cw[:3, 3]) < 0.05
    assert inliers[~out].mean() > 0.9
    assert inliers[out].mean() < 0.1


def test_pnp_rejects_too_few_points():
    with pytest.raises(DegenerateGeometryError, match="at least 4"):
        solve_pnp_ransac(np.zeros((3, 3)), np.zeros((3, 2)), K_TUM1)


def test_pnp_reports_pure_noise_as_failure():
    rng = np.random.default_rng(22)
    Xw = rng.uniform([-3, -3, 3], [3, 3, 8], size=(60, 3))
    uv = rng.uniform([0, 0], IMAGE_SIZE, size=(60, 2))
    with pytest.raises(DegenerateGeometryError, match="PnP RANSAC"):
        solve_pnp_ransac(Xw, uv, K_TUM1, min_inliers=30)


@pytest.mark.parametrize("fix_scale", [False, True])
def test_sim3_horn_exact(fix_scale):
    rng = np.random.default_rng(23)
    s_true = 1.0 if fix_scale else 2.7
    R = so3_exp([0.7, -1.2, 0.4])
    t = np.array([1.0, -3.0, 0.5])
    P1 = rng.normal(size=(30, 3))
    P2 = s_true * P1 @ R.T + t
    s, R_est, t_est = sim3_horn(P1, P2, fix_scale=fix_scale)
    assert np.isclose(s, s_true, rtol=1e-10)
    np.testing.assert_allclose(R_est, R, atol=1e-10)
    np.testing.assert_allclose(t_est, t, atol=1e-9)


def test_sim3_horn_with_noise_and_large_rotation():
    rng = np.random.default_rng(24)
    R = so3_exp(np.array([0.0, 0.0, 1.0]) * 3.0)  # close to 180 deg
    P1 = rng.normal(size=(200, 3)) * 2
    P2 = 0.4 * P1 @ R.T + np.array([0.2, 0.1, -0.3]) + rng.normal(0, 0.01, size=(200, 3))
    s, R_est, t_est = sim3_horn(P1, P2)
    assert abs(s - 0.4) < 0.005 and rotation_angle_deg(R_est @ R.T) < 0.3


def test_sim3_horn_rejects_collinear_points():
    P = np.outer(np.arange(5.0), [1.0, 2.0, 3.0])
    with pytest.raises(DegenerateGeometryError, match="collinear"):
        sim3_horn(P, P)


def test_sim3_ransac_known_similarity_with_outliers():
    rng = np.random.default_rng(25)
    n = 120
    # P1: points in camera 1, P2 = S21 P1 in camera 2 (a scaled, rotated, shifted copy, still in front)
    uv1 = rng.uniform([0, 0], IMAGE_SIZE, size=(n, 2))
    rays = np.column_stack([(uv1 - K_TUM1[:2, 2]) / np.diag(K_TUM1)[:2], np.ones(n)])
    P1 = rays * rng.uniform(3, 6, size=(n, 1))
    s_true, R, t = 1.8, so3_exp([0.02, 0.1, -0.03]), np.array([0.3, -0.1, 0.5])
    P2 = s_true * P1 @ R.T + t
    uv2 = project(K_TUM1, P2) + rng.normal(0, 0.5, size=(n, 2))
    uv1 = uv1 + rng.normal(0, 0.5, size=(n, 2))
    out = rng.random(n) < 0.3
    P2[out] += rng.normal(0, 1.0, size=(int(out.sum()), 3))
    res = sim3_ransac(P1, P2, uv1, uv2, K_TUM1, K_TUM1, iterations=300, min_inliers=20, seed=0)
    assert res is not None
    assert abs(res.s - s_true) / s_true < 0.01
    assert rotation_angle_deg(res.R @ R.T) < 0.5
    assert res.inliers[~out].mean() > 0.9 and res.inliers[out].mean() < 0.1


def test_sim3_ransac_returns_none_for_unrelated_sets():
    rng = np.random.default_rng(26)
    P1 = rng.uniform([-2, -2, 3], [2, 2, 6], size=(50, 3))
    P2 = rng.uniform([-2, -2, 3], [2, 2, 6], size=(50, 3))
    uv1, uv2 = project(K_TUM1, P1), project(K_TUM1, P2)
    assert sim3_ransac(P1, P2, uv1, uv2, K_TUM1, K_TUM1, min_inliers=20, seed=1) is None
