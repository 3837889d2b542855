"""optimize_map on a small synthetic map: the batched normal/depth update equals Map's per-point one,
outliers leave the map, and the stop flag (ORB-SLAM2's pbStopFlag) is honoured."""

from __future__ import annotations

import copy

import numpy as np

from hetslam.camera import PinholeCamera
from hetslam.geometry import invert_pose, make_pose, so3_exp
from hetslam.map import KeyFrame, Map, MapPoint, ScalePyramid
from hetslam.map.bundle import optimize_map

CAM = PinholeCamera(500.0, 500.0, 319.5, 239.5, 640, 480)


def scene_map(seed=0, n_kf=6, n_pts=120, n_outliers=6):
    """Keyframes moving sideways with perturbed poses (but the first two), points seen by all of them
    with 0.5 px noise at random pyramid levels, a few observations moved 30 px off (outliers)."""
    rng = np.random.default_rng(seed)
    true = {k: invert_pose(make_pose(so3_exp([0.0, 0.03 * k, 0.0]), [0.25 * k, 0.02 * k, 0.0])) for k in range(n_kf)}
    X = rng.uniform([-2.0, -1.5, 4.0], [3.0, 1.5, 9.0], (n_pts, 3))
    m = Map(ScalePyramid(1.2, 8))
    for k, T in true.items():
        Xc = X @ T[:3, :3].T + T[:3, 3]
        uv = CAM.K[:2, :2] @ (Xc[:, :2] / Xc[:, 2:]).T
        uv = uv.T + CAM.K[:2, 2] + rng.normal(0, 0.5, (n_pts, 2))
        T0 = T if k < 2 else make_pose(so3_exp(rng.normal(0, 0.005, 3)), rng.normal(0, 0.03, 3)) @ T
        m.add_keyframe(KeyFrame(k, k, float(k), T0, uv, uv.copy(), rng.integers(0, 3, n_pts), np.zeros(n_pts),
                                rng.integers(0, 256, (n_pts, 32), dtype=np.uint8), np.full(n_pts, -1, np.int64)))
    for i in range(n_pts):
        pid = 1000 + i
        m.add_point(MapPoint(pid, X[i] + rng.normal(0, 0.05, 3), rng.integers(0, 256, 32, dtype=np.uint8), 0, 0))
        for k in range(n_kf):
            m.add_observation(pid, k, i)
    bad = [(1000 + int(i), 2 + int(rng.integers(0, n_kf - 2))) for i in rng.choice(n_pts, n_outliers, replace=False)]
    for pid, k in bad:
        m.keyframes[k].uvu[pid - 1000] += 30.0
    return m, true, bad


def test_optimize_map_refines_drops_outliers_and_updates_normals_like_the_map_does():
    m, true, bad = scene_map()
    removed = optimize_map(m, CAM, fixed={0, 1}, iterations=5, kf_subset=[2, 3, 4, 5])
    assert removed == len(bad)
    for pid, k in bad:
        assert k not in m.points[pid].observations
    for k in (2, 3, 4, 5):
        assert np.linalg.norm(m.keyframes[k].center - invert_pose(true[k])[:3, 3]) < 0.02
    # the batched normal/depth update gives what Map.update_normal_and_depth gives point by point
    ref = copy.deepcopy(m)
    for pid in ref.points:
        ref.update_normal_and_depth(pid)
    for pid, p in m.points.items():
        np.testing.assert_allclose(p.normal, ref.points[pid].normal, atol=1e-12)
        assert abs(p.max_dist - ref.points[pid].max_dist) < 1e-12
        assert abs(p.min_dist - ref.points[pid].min_dist) < 1e-12
        assert p.max_dist > p.min_dist > 0


def test_stop_flag_set_before_optimize_map_leaves_the_map_alone():
    m, _, bad = scene_map(seed=1)
    before = {k: kf.T_cw.copy() for k, kf in m.keyframes.items()}
    pos = {pid: p.pos.copy() for pid, p in m.points.items()}
    assert optimize_map(m, CAM, fixed={0, 1}, iterations=5, kf_subset=[2, 3, 4, 5], should_stop=lambda: True) == 0
    for k, T in before.items():
        np.testing.assert_array_equal(m.keyframes[k].T_cw, T)
    for pid, x in pos.items():
        np.testing.assert_array_equal(m.points[pid].pos, x)
    assert all(k in m.points[pid].observations for pid, k in bad)


def test_stop_flag_after_one_iteration_writes_that_result_back():
    m, true, _ = scene_map(seed=2)
    m0 = copy.deepcopy(m)
    asked = []
    optimize_map(m, CAM, fixed={0, 1}, iterations=5, kf_subset=[2, 3, 4, 5],
                 should_stop=lambda: asked.append(1) or len(asked) > 1)
    assert len(asked) == 2  # before iteration 1 (go on), before iteration 2 (stop); no second pass asked
    err = [np.linalg.norm(m.keyframes[k].center - invert_pose(true[k])[:3, 3]) for k in (2, 3, 4, 5)]
    err0 = [np.linalg.norm(m0.keyframes[k].center - invert_pose(true[k])[:3, 3]) for k in (2, 3, 4, 5)]
    assert max(err) < max(err0)
