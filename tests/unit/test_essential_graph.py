"""Essential-graph optimization on GTSAM Similarity3: a ring of keyframes with accumulated scale and
rotation drift closed by one loop edge, against the exact ring."""

import numpy as np
import pytest

from hetslam.errors import OptimizationError
from hetslam.geometry import invert_pose, rotation_angle_deg, so3_exp
from hetslam.optimize.essential_graph import (
    correct_points,
    essential_graph_edges,
    optimize_essential_graph,
    sim3_inverse,
    sim3_matrix,
    sim3_parts,
    sim3_to_pose,
)

N = 40


def ring_pose(i, n=N, radius=2.0):
    """T_cw of a camera on a circle, looking outward."""
    phi = 2 * np.pi * i / n
    z = np.array([np.sin(phi), 0.0, np.cos(phi)])
    y = np.array([0.0, 1.0, 0.0])
    R_wc = np.column_stack([np.cross(y, z), y, z])
    T = np.eye(4)
    T[:3, :3] = R_wc.T
    T[:3, 3] = -R_wc.T @ (radius * z)
    return T


def centre(T):
    s, R, t = sim3_parts(T)
    return -R.T @ t / s


def drifting_ring(scale_drift=1.01, rot_drift=(0.004, 0.01, -0.003)):
    """(truth, drifted T_cw, final local scale): the drifted map integrates the true relative motions with a
    small rotation error per step and a local scale growing by scale_drift per step, as monocular SLAM
    drifts (steps measured in drifted units = local scale x metres)."""
    truth = [ring_pose(i) for i in range(N)]
    drift = so3_exp(np.array(rot_drift))
    est, lam = [truth[0]], 1.0
    for i in range(N - 1):
        rel = truth[i + 1] @ invert_pose(truth[i])
        est.append(sim3_matrix(1.0, drift @ rel[:3, :3], lam * rel[:3, 3]) @ est[-1])
        lam *= scale_drift
    return truth, {i: est[i] for i in range(N)}, lam / scale_drift


def loop_correction(truth, lam):
    """ORB-SLAM2's corrected S_cw of the last keyframe: S_cm S_mw with the loop keyframe 0 at its true pose
    and the measured Sim3 carrying the local scale lam of the current keyframe."""
    T = truth[-1]
    return sim3_matrix(lam, T[:3, :3], lam * T[:3, 3])


def test_drifting_ring_is_corrected():
    truth, poses, lam = drifting_ring()
    before = max(np.linalg.norm(centre(poses[i]) - centre(truth[i])) for i in range(N))
    rot_before = max(rotation_angle_deg(poses[i][:3, :3] @ truth[i][:3, :3].T) for i in range(N))
    res = optimize_essential_graph(poses, [(i, i + 1) for i in range(N - 1)], fixed={0},
                                   corrected={N - 1: loop_correction(truth, lam)}, loop_edges=[(N - 1, 0)])
    err = [np.linalg.norm(centre(res.poses[i]) - centre(truth[i])) for i in range(N)]
    rot = [rotation_angle_deg(res.poses[i][:3, :3] @ truth[i][:3, :3].T) for i in range(N)]
    assert before > 1.0  # metres, on a ring of radius 2
    assert max(err) < 0.15 * before
    assert rot_before > 20.0 and max(rot) < 0.15 * rot_before
    assert err[0] == 0.0 and err[-1] < 0.05
    assert res.final_error < 0.01 * res.initial_error
    # the per-keyframe scales take up the drift smoothly from 1 at the loop keyframe to lam
    s = np.array([res.scales[i] for i in range(N)])
    assert s[0] == pytest.approx(1.0) and np.all(np.diff(s) > 0) and s[-1] == pytest.approx(lam, rel=0.02)
    # rigid output
    for T in res.poses.values():
        assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9) and np.allclose(T[3], [0, 0, 0, 1])


def test_no_loop_means_no_change():
    truth, poses, lam = drifting_ring()
    res = optimize_essential_graph(poses, [(i, i + 1) for i in range(N - 1)], fixed={0})
    assert all(np.allclose(res.poses[i], poses[i], atol=1e-8) for i in range(N))


def test_explicit_measurements_and_weights():
    truth, poses, lam = drifting_ring(scale_drift=1.0, rot_drift=(0, 0, 0))
    # exact measurements from the truth with weight 10 pull the drift-free chain onto the truth
    edges = [(i, i + 1, truth[i + 1] @ invert_pose(truth[i]), 10.0) for i in range(N - 1)]
    res = optimize_essential_graph(poses, edges, fixed={0})
    assert max(np.linalg.norm(centre(res.poses[i]) - centre(truth[i])) for i in range(N)) < 1e-6


def test_map_points_move_with_their_reference_keyframe():
    truth, poses, lam = drifting_ring()
    res = optimize_essential_graph(poses, [(i, i + 1) for i in range(N - 1)], fixed={0},
                                   corrected={N - 1: loop_correction(truth, lam)}, loop_edges=[(N - 1, 0)])
    rng = np.random.default_rng(0)
    ref = rng.integers(0, N, 200)
    X_cam = rng.uniform([-1, -1, 2], [1, 1, 5], (200, 3))  # points in their reference camera, drifted units
    X_w = np.array([(sim3_inverse(res.initial[r]) @ np.r_[x, 1])[:3] for r, x in zip(ref, X_cam)])
    moved = correct_points(X_w, ref, res.initial, res.sim3)
    # each point keeps its coordinates in its reference camera under the corrected Sim3
    back = np.array([(res.sim3[r] @ np.r_[x, 1])[:3] for r, x in zip(ref, moved)])
    assert np.allclose(back, X_cam, atol=1e-9)
    with pytest.raises(OptimizationError, match="reference keyframe 999"):
        correct_points(X_w[:1], np.array([999]), res.initial, res.sim3)


def test_essential_graph_edges_deduplicate():
    parents = {0: None, 1: 0, 2: 1, 3: 2}
    covis = {0: {1: 150, 3: 20}, 1: {0: 150, 2: 120}, 3: {0: 120}}
    edges = essential_graph_edges(parents, covis, loop_edges=[(3, 0)], skip=[(2, 3)])
    assert sorted(map(frozenset, edges), key=sorted) == sorted(
        map(frozenset, [(1, 0), (2, 1), (3, 0)]), key=sorted)


def test_bad_input():
    truth, poses, lam = drifting_ring()
    edges = [(i, i + 1) for i in range(N - 1)]
    with pytest.raises(OptimizationError, match="no keyframe is fixed"):
        optimize_essential_graph(poses, edges, fixed=())
    with pytest.raises(OptimizationError, match="without a pose"):
        optimize_essential_graph(poses, edges + [(0, 77)], fixed={0})
    with pytest.raises(OptimizationError, match="not a similarity"):
        optimize_essential_graph({**poses, 3: np.diag([1.0, 1.0, -1.0, 1.0])}, edges, fixed={0})
    with pytest.raises(OptimizationError, match="weight"):
        optimize_essential_graph(poses, [(0, 1, None, 0.0)], fixed={0})
    with pytest.raises(OptimizationError, match="no edges"):
        optimize_essential_graph(poses, [], fixed={0})
    with pytest.raises(OptimizationError, match="corrected keyframes"):
        optimize_essential_graph(poses, edges, fixed={0}, corrected={500: np.eye(4)})


def test_sim3_helpers():
    S = sim3_matrix(2.5, so3_exp(np.array([0.1, 0.2, 0.3])), [1.0, -2.0, 0.5])
    assert np.allclose(S @ sim3_inverse(S), np.eye(4))
    T = sim3_to_pose(S)
    assert np.allclose(centre(T), centre(S))
