import numpy as np
import pytest

from hetslam.errors import OptimizationError
from hetslam.geometry import invert_pose, make_pose, rotation_angle_deg, so3_exp
from geometry_scenes import IMAGE_SIZE, K_TUM1
from hetslam.optimize import bundle_adjust, observation_chi2
from hetslam.optimize.bundle import SOLVERS


def ba_scene(n_kf=5, n_pts=150, noise=0.5, outlier_ratio=0.05, seed=0):
    rng = np.random.default_rng(seed)
    poses = {}
    for k in range(n_kf):  # camera moving sideways along x, slightly turning
        T_wc = make_pose(so3_exp([0.0, 0.03 * k, 0.0]), [0.25 * k, 0.02 * k, 0.0])
        poses[10 + k] = invert_pose(T_wc)
    pts = {100 + i: rng.uniform([-2.0, -1.5, 4.0], [3.0, 1.5, 9.0]) for i in range(n_pts)}
    kf_ids, pt_ids, uv = [], [], []
    for k, T in poses.items():
        for p, X in pts.items():
            Xc = T[:3, :3] @ X + T[:3, 3]
            u = K_TUM1[0, 0] * Xc[0] / Xc[2] + K_TUM1[0, 2]
            v = K_TUM1[1, 1] * Xc[1] / Xc[2] + K_TUM1[1, 2]
            if Xc[2] > 0 and 0 <= u < IMAGE_SIZE[0] and 0 <= v < IMAGE_SIZE[1]:
                kf_ids.append(k)
                pt_ids.append(p)
                uv.append([u, v])
    uv = np.array(uv) + rng.normal(0, noise, size=(len(uv), 2))
    out = rng.random(len(uv)) < outlier_ratio
    uv[out] += rng.uniform(15, 40, size=(int(out.sum()), 2)) * rng.choice([-1, 1], size=(int(out.sum()), 2))
    inv_s2 = np.ones(len(uv))
    return poses, pts, (np.array(kf_ids), np.array(pt_ids), uv, inv_s2), out


def perturb(poses, pts, fixed, rng, rot=0.01, trans=0.05, pt_noise=0.1):
    p2 = {k: (T if k in fixed else make_pose(so3_exp(rng.normal(0, rot, 3)), rng.normal(0, trans, 3)) @ T)
          for k, T in poses.items()}
    x2 = {p: X + rng.normal(0, pt_noise, 3) for p, X in pts.items()}
    return p2, x2


@pytest.mark.parametrize("solver", SOLVERS)
def test_local_ba_recovers_ground_truth_and_flags_outliers(solver):
    poses, pts, obs, out = ba_scene(seed=1)
    fixed = {10, 11}  # two fixed keyframes fix the gauge including scale
    rng = np.random.default_rng(2)
    p0, x0 = perturb(poses, pts, fixed, rng)
    res = bundle_adjust(p0, fixed, x0, obs, K_TUM1, solver=solver, iterations=5)
    assert res.final_chi2 < 0.05 * res.initial_chi2
    for k in poses:
        assert rotation_angle_deg(res.poses[k][:3, :3] @ poses[k][:3, :3].T) < 0.3  # 0.5 px noise, 0.25 m fixed baseline
        assert np.linalg.norm(res.poses[k][:3, 3] - poses[k][:3, 3]) < 0.03
    np.testing.assert_array_equal(res.poses[10], p0[10])  # fixed keyframes untouched
    err = np.array([np.linalg.norm(res.points[p] - pts[p]) / np.linalg.norm(pts[p]) for p in pts])
    err0 = np.array([np.linalg.norm(x0[p] - pts[p]) / np.linalg.norm(pts[p]) for p in pts])
    assert np.median(err) < 0.01 < np.median(err0)
    assert res.outlier_obs[out].mean() > 0.95
    assert res.outlier_obs[~out].mean() < 0.03
    # 0.5 px noise with unit information: E[chi2] = 2 x 0.25, less the dof the estimate absorbs
    chi2, _ = observation_chi2(res.poses, res.points, *obs, K_TUM1)
    assert 0.25 < chi2[~res.outlier_obs].mean() < 0.55


@pytest.mark.parametrize("solver", SOLVERS)
def test_global_ba_single_fixed_keyframe_matches_up_to_scale(solver):
    poses, pts, obs, _ = ba_scene(seed=3, outlier_ratio=0.0)
    rng = np.random.default_rng(4)
    p0, x0 = perturb(poses, pts, {10}, rng, rot=0.005, trans=0.02, pt_noise=0.05)
    res = bundle_adjust(p0, {10}, x0, obs, K_TUM1, solver=solver, iterations=20, second_pass_iterations=0)
    assert res.final_chi2 < 0.05 * res.initial_chi2
    # one fixed keyframe leaves the scale free: compare camera centres after fitting the scale
    c_true = np.array([invert_pose(poses[k])[:3, 3] for k in sorted(poses)])
    c_est = np.array([invert_pose(res.poses[k])[:3, 3] for k in sorted(poses)])
    s = np.sum(c_true * c_est) / np.sum(c_est * c_est)
    assert np.abs(s * c_est - c_true).max() < 0.03
    for k in poses:
        assert rotation_angle_deg(res.poses[k][:3, :3] @ poses[k][:3, :3].T) < 0.3  # 0.5 px noise, 0.25 m fixed baseline


@pytest.mark.parametrize("solver", SOLVERS)
def test_points_with_one_observation_are_left_untouched(solver):
    poses, pts, obs, _ = ba_scene(n_kf=3, n_pts=60, seed=5, outlier_ratio=0.0)
    kf_ids, pt_ids, uv, w = obs
    lonely = 100000
    X_lonely = np.array([0.3, 0.2, 5.0])
    pts = dict(pts)
    pts[lonely] = X_lonely
    obs = (np.append(kf_ids, 12), np.append(pt_ids, lonely), np.vstack([uv, [300.0, 200.0]]), np.append(w, 1.0))
    res = bundle_adjust(poses, {10, 11}, pts, obs, K_TUM1, solver=solver)
    np.testing.assert_array_equal(res.points[lonely], X_lonely)
    assert res.outlier_obs[-1]  # it does not reproject near (300, 200)


@pytest.mark.parametrize("solver", SOLVERS)
def test_point_behind_camera_is_an_outlier(solver):
    poses, pts, obs, _ = ba_scene(n_kf=3, n_pts=60, seed=6, outlier_ratio=0.0)
    kf_ids, pt_ids, uv, w = obs
    pts = dict(pts)
    behind = 100001
    pts[behind] = np.array([0.0, 0.0, -4.0])
    obs = (np.append(kf_ids, [10, 11]), np.append(pt_ids, [behind, behind]),
           np.vstack([uv, [[320.0, 240.0], [330.0, 240.0]]]), np.append(w, [1.0, 1.0]))
    res = bundle_adjust(poses, {10}, pts, obs, K_TUM1, solver=solver)
    assert res.outlier_obs[-2:].all()


@pytest.mark.parametrize("solver", SOLVERS)
def test_no_fixed_keyframe_is_a_gauge_error(solver):
    poses, pts, obs, _ = ba_scene(n_kf=2, n_pts=20, seed=7)
    with pytest.raises(OptimizationError, match="fixed"):
        bundle_adjust(poses, set(), pts, obs, K_TUM1, solver=solver)


@pytest.mark.parametrize("solver", SOLVERS)
def test_bad_observations_are_named(solver):
    poses, pts, obs, _ = ba_scene(n_kf=2, n_pts=20, seed=8)
    kf_ids, pt_ids, uv, w = obs
    with pytest.raises(OptimizationError, match="unknown keyframes"):
        bundle_adjust(poses, {10}, pts, (kf_ids + 100, pt_ids, uv, w), K_TUM1, solver=solver)
    with pytest.raises(OptimizationError, match="disagree"):
        bundle_adjust(poses, {10}, pts, (kf_ids, pt_ids[:-1], uv, w), K_TUM1, solver=solver)
    with pytest.raises(OptimizationError, match="no observations"):
        bundle_adjust(poses, {10}, pts, (kf_ids[:0], pt_ids[:0], uv[:0], w[:0]), K_TUM1, solver=solver)


def stop_after(n):
    """A should_stop that says stop from its (n+1)-th question on, counting the questions."""
    asked = []

    def should_stop():
        asked.append(1)
        return len(asked) > n
    return should_stop, asked


@pytest.mark.parametrize("solver", SOLVERS)
def test_stop_flag_after_the_first_iteration_ends_early_with_a_valid_result(solver):
    poses, pts, obs, out = ba_scene(seed=1)
    fixed = {10, 11}
    p0, x0 = perturb(poses, pts, fixed, np.random.default_rng(2))
    full = bundle_adjust(p0, fixed, x0, obs, K_TUM1, solver=solver, iterations=5)
    assert not full.stopped and full.iterations > 2
    should_stop, asked = stop_after(1)
    res = bundle_adjust(p0, fixed, x0, obs, K_TUM1, solver=solver, iterations=5, should_stop=should_stop)
    assert res.stopped and res.iterations == 1  # one LM iteration, then no more, and no second pass
    assert len(asked) == 2
    np.testing.assert_array_equal(res.poses[10], p0[10])
    chi2, _ = observation_chi2(res.poses, res.points, *obs, K_TUM1)
    assert np.all(np.isfinite(chi2[~res.outlier_obs]))
    assert res.final_chi2 < 0.5 * res.initial_chi2  # the one iteration did move toward the solution
    for k in poses:  # and the result is usable, if less refined than the full run's
        assert np.linalg.norm(res.poses[k][:3, 3] - poses[k][:3, 3]) < 0.1
    assert res.outlier_obs[out].mean() > 0.8  # outliers classified on the result so far


@pytest.mark.parametrize("solver", SOLVERS)
def test_stop_flag_between_the_passes_skips_the_second_and_never_set_changes_nothing(solver):
    poses, pts, obs, _ = ba_scene(seed=1)
    fixed = {10, 11}
    p0, x0 = perturb(poses, pts, fixed, np.random.default_rng(2))
    first = bundle_adjust(p0, fixed, x0, obs, K_TUM1, solver=solver, iterations=5, second_pass_iterations=0)
    never, asked = stop_after(10**6)
    full = bundle_adjust(p0, fixed, x0, obs, K_TUM1, solver=solver, iterations=5, should_stop=never)
    plain = bundle_adjust(p0, fixed, x0, obs, K_TUM1, solver=solver, iterations=5)
    assert not full.stopped and full.iterations == plain.iterations and len(asked) > 0
    for k in poses:
        np.testing.assert_allclose(full.poses[k], plain.poses[k], atol=1e-12)
    # stop asked first after pass 1's iterations: then pass 2 is skipped, the result is pass 1's
    should_stop, _ = stop_after(first.iterations)
    res = bundle_adjust(p0, fixed, x0, obs, K_TUM1, solver=solver, iterations=5, should_stop=should_stop)
    assert res.stopped and res.iterations == first.iterations
    for k in poses:
        np.testing.assert_allclose(res.poses[k], first.poses[k], atol=1e-12)


@pytest.mark.parametrize("solver", SOLVERS)
def test_stop_flag_set_from_the_start_leaves_everything_as_given(solver):
    poses, pts, obs, _ = ba_scene(n_kf=3, n_pts=60, seed=5)
    p0, x0 = perturb(poses, pts, {10}, np.random.default_rng(3))
    res = bundle_adjust(p0, {10}, x0, obs, K_TUM1, solver=solver, should_stop=lambda: True)
    assert res.stopped and res.iterations == 0
    for k in poses:
        np.testing.assert_array_equal(res.poses[k], p0[k])
    for p in pts:
        np.testing.assert_array_equal(res.points[p], x0[p])
