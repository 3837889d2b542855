"""The global BA in three steps (copy, solve, merge: hetslam.loop.global_ba) on a small exact map: with
nothing added in between it writes what one LM run without a robust kernel over the whole map writes
(ORB-SLAM2's GlobalBundleAdjustemnt(..., bRobust=false)) and erases no observation, not even a gross
outlier; keyframes and points added after the copy follow their spanning-tree parent and reference
keyframe (ORB-SLAM2 RunGlobalBundleAdjustment)."""

from __future__ import annotations

import copy

import numpy as np

from hetslam.camera import PinholeCamera
from hetslam.geometry import make_pose, so3_exp
from hetslam.loop.global_ba import global_ba_problem, merge_global_ba, solve_global_ba
from hetslam.map import KeyFrame, Map, MapPoint, ScalePyramid
from hetslam.optimize import bundle_adjust

CAM = PinholeCamera(500.0, 500.0, 319.5, 239.5, 640, 480)


def _map(seed: int = 0, n_kf: int = 5, n_pts: int = 120) -> Map:
    """Keyframes 0.3 m apart along x looking at points 4-8 m ahead; observations exact + 0.5 px noise,
    then every pose but the first and every point perturbed (what a loop correction leaves to fix)."""
    rng = np.random.default_rng(seed)
    m = Map(ScalePyramid(1.2, 8))
    X = np.c_[rng.uniform(-2, 3, n_pts), rng.uniform(-1.5, 1.5, n_pts), rng.uniform(4, 8, n_pts)]
    for k in range(n_kf):
        T = make_pose(np.eye(3), np.array([-0.3 * k, 0.0, 0.0]))
        xc = X @ T[:3, :3].T + T[:3, 3]
        uv = CAM.K[:2, :2] @ (xc[:, :2] / xc[:, 2:]).T
        uv = uv.T + CAM.K[:2, 2] + rng.normal(0, 0.5, (n_pts, 2))
        Tp = T.copy()
        if k > 0:
            Tp = make_pose(so3_exp(rng.normal(0, 0.01, 3)), rng.normal(0, 0.03, 3)) @ T
        m.add_keyframe(KeyFrame(k, k, float(k), Tp, uv, uv.copy(), np.zeros(n_pts, np.int64), np.zeros(n_pts),
                                rng.integers(0, 256, (n_pts, 32), dtype=np.uint8), np.full(n_pts, -1, np.int64)))
        m.parent[k] = k - 1 if k else -1
    for i in range(n_pts):
        m.add_point(MapPoint(1000 + i, X[i] + rng.normal(0, 0.05, 3), rng.integers(0, 256, 32, dtype=np.uint8), 0, 0))
        for k in range(n_kf):
            m.add_observation(1000 + i, k, i)
    m._reset_changes()
    return m


def _whole_map_ba(m: Map, iterations: int, **kw):
    """bundle_adjust over every keyframe and point of m, keyframe 0 fixed, from arrays built here."""
    kf, pt, uv, inv_s2 = [], [], [], []
    for pid, p in m.points.items():
        for k, i in p.observations.items():
            kf.append(k), pt.append(pid), uv.append(m.keyframes[k].uvu[i])
            inv_s2.append(m.pyramid.inv_level_sigma2[int(m.keyframes[k].octave[i])])
    return bundle_adjust({k: f.T_cw for k, f in m.keyframes.items()}, {0}, {p: q.pos for p, q in m.points.items()},
                         (np.array(kf), np.array(pt), np.array(uv), np.array(inv_s2)), CAM.K, iterations=iterations,
                         **kw)


def test_merge_without_new_keyframes_writes_one_lm_run_without_a_kernel():
    m = _map()
    ref = _whole_map_ba(copy.deepcopy(m), 10, robust=False, second_pass_iterations=0)
    problem = global_ba_problem(m, {0})
    result = solve_global_ba(problem, CAM, 10)
    stats = merge_global_ba(m, problem, result)
    assert stats.propagated_keyframes == 0 and stats.propagated_points == 0 and stats.optimized_keyframes == 4
    for k in m.keyframes:
        np.testing.assert_allclose(m.keyframes[k].T_cw, ref.poses[k], atol=1e-12)
    for pid in m.points:
        np.testing.assert_allclose(m.points[pid].pos, ref.points[pid], atol=1e-12)
    assert m.dirty_kfs == {1, 2, 3, 4} and m.dirty_points == set(m.points)
    # the BA really corrected the perturbation: keyframe 4 back near x = 1.2 m
    assert abs(np.linalg.inv(m.keyframes[4].T_cw)[0, 3] - 1.2) < 0.02


def test_a_gross_outlier_is_neither_down_weighted_nor_erased():
    m = _map(seed=2)
    m.keyframes[3].uvu[7] += 40.0  # one observation 40 px off
    robust = _whole_map_ba(copy.deepcopy(m), 10, robust=True, second_pass_iterations=0)
    plain = _whole_map_ba(copy.deepcopy(m), 10, robust=False, second_pass_iterations=0)
    n_obs = sum(len(p.observations) for p in m.points.values())
    problem = global_ba_problem(m, {0})
    stats = merge_global_ba(m, problem, solve_global_ba(problem, CAM, 10))
    # the kernel would have moved keyframe 3 elsewhere: the merged pose is the kernel-free one
    assert np.abs(robust.poses[3] - plain.poses[3]).max() > 1e-6
    np.testing.assert_allclose(m.keyframes[3].T_cw, plain.poses[3], atol=1e-12)
    assert stats.outliers_flagged >= 1 and 3 in m.points[1007].observations
    assert sum(len(p.observations) for p in m.points.values()) == n_obs


def test_keyframes_and_points_added_after_the_copy_follow_the_correction():
    m = _map(seed=1)
    problem = global_ba_problem(m, {0})
    # local mapping goes on while the BA runs: a keyframe (child of 4) and a point only it observes
    T_new = make_pose(so3_exp(np.array([0.0, 0.02, 0.0])), np.array([-1.5, 0.0, 0.1])) @ np.eye(4)
    n = 10
    m.add_keyframe(KeyFrame(5, 5, 5.0, T_new, np.full((n, 2), 300.0), np.full((n, 2), 300.0), np.zeros(n, np.int64),
                            np.zeros(n), np.zeros((n, 32), np.uint8), np.full(n, -1, np.int64)))
    m.parent[5] = 4
    m.add_keyframe(KeyFrame(6, 6, 6.0, T_new @ make_pose(np.eye(3), np.array([-0.1, 0, 0])), np.full((n, 2), 300.0),
                            np.full((n, 2), 300.0), np.zeros(n, np.int64), np.zeros(n), np.zeros((n, 32), np.uint8),
                            np.full(n, -1, np.int64)))
    m.parent[6] = 5
    p_new = np.array([0.5, 0.2, 6.0])
    m.add_point(MapPoint(5000, p_new.copy(), np.zeros(32, np.uint8), 6, 6))
    m.add_observation(5000, 6, 0)
    before = {k: kf.T_cw.copy() for k, kf in m.keyframes.items()}
    x_in_6 = before[6][:3, :3] @ p_new + before[6][:3, 3]
    result = solve_global_ba(problem, CAM, 10)
    stats = merge_global_ba(m, problem, result)
    assert stats.propagated_keyframes == 2 and stats.propagated_points == 1
    assert not np.allclose(m.keyframes[4].T_cw, before[4])  # the parent was corrected ...
    for child, parent in ((5, 4), (6, 5)):  # ... and the new keyframes kept their pose relative to it
        np.testing.assert_allclose(m.keyframes[child].T_cw @ np.linalg.inv(m.keyframes[parent].T_cw),
                                   before[child] @ np.linalg.inv(before[parent]), atol=1e-9)
    T6 = m.keyframes[6].T_cw
    np.testing.assert_allclose(T6[:3, :3] @ m.points[5000].pos + T6[:3, 3], x_in_6, atol=1e-9)
    assert {5, 6} <= m.dirty_kfs and 5000 in m.dirty_points
    np.testing.assert_array_equal(m.keyframes[0].T_cw, before[0])  # the fixed first keyframe stays
