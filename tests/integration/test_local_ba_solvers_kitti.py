"""The two local-BA solvers (bundle_adjust solver="gtsam" | "schur") on a real local BA: KITTI 07,
the first 40 frames mapped in sync, then the local window of the newest keyframe gathered as the
local mapper gathers it (map/bundle.py) and perturbed, so that there is something to optimize."""

from __future__ import annotations

import numpy as np
import pytest

from hetslam.geometry import invert_pose, make_pose, rotation_angle_deg, so3_exp
from hetslam.map.bundle import _gather_observations
from hetslam.map.persistence import load_map
from hetslam.optimize import bundle_adjust

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def local_ba_problem(kitti07_map40):
    path, cfg = kitti07_map40
    m = load_map(path).map
    newest = max(m.keyframes)
    local = [newest] + m.best_covisibles(newest, 14)  # as LocalMapper: 15 keyframes at most
    pids = np.unique(np.concatenate([m.keyframes[k].tracked_points() for k in local])).tolist()
    kf, pt, uv, octave = _gather_observations(m, pids)
    involved = set(kf.tolist())
    first = min(m.keyframes)
    fixed = {first} | (involved - set(local))
    rng = np.random.default_rng(0)
    scale = np.median([np.linalg.norm(invert_pose(m.keyframes[k].T_cw)[:3, 3]) for k in involved])
    poses = {k: (m.keyframes[k].T_cw if k in fixed else
                 make_pose(so3_exp(rng.normal(0, 2e-3, 3)), rng.normal(0, 2e-3 * scale, 3)) @ m.keyframes[k].T_cw)
             for k in involved}
    points = {p: m.points[p].pos for p in pids}
    obs = (kf, pt, uv, m.pyramid.inv_level_sigma2[octave])
    return poses, fixed & involved, points, obs, cfg.camera.K, scale


def test_schur_and_gtsam_agree_on_a_real_local_ba(local_ba_problem):
    """Tolerances: the two LMs damp differently (GTSAM's and g2o's rules) and GTSAM stops early on
    its relative-decrease test while g2o runs all 5 + 10 iterations, so they are not bit-equal:
    outlier flags may differ on a few borderline observations (chi2 near 5.991), poses agree to
    1e-3 of the scene's scale and 0.05 deg (the perturbation was 2e-3 and ~0.2 deg), the final
    chi2 of each within 1 % of the other's, and schur's no worse than GTSAM's by more than that."""
    poses, fixed, points, obs, K, scale = local_ba_problem
    assert len(poses) - len(fixed) >= 5 and len(obs[0]) > 2000  # a local BA of some size
    a = bundle_adjust(poses, fixed, points, obs, K, solver="gtsam")
    b = bundle_adjust(poses, fixed, points, obs, K, solver="schur")
    assert b.iterations == 15
    n_obs = len(obs[0])
    assert (a.outlier_obs != b.outlier_obs).sum() <= max(3, n_obs // 1000)
    diffs, moves = [], []
    for k in poses:
        if k in fixed:
            np.testing.assert_array_equal(b.poses[k], poses[k])
            continue
        d = np.linalg.norm(invert_pose(a.poses[k])[:3, 3] - invert_pose(b.poses[k])[:3, 3])
        assert d < 1e-3 * scale, (k, d, scale)
        assert rotation_angle_deg(a.poses[k][:3, :3] @ b.poses[k][:3, :3].T) < 0.05
        diffs.append(d)
        moves.append(np.linalg.norm(invert_pose(poses[k])[:3, 3] - invert_pose(b.poses[k])[:3, 3]))
    assert max(diffs) < 0.1 * np.median(moves)  # the solvers differ far less than the BA moved the poses
    assert b.final_chi2 == pytest.approx(a.final_chi2, rel=0.01)
    assert b.final_chi2 < 0.5 * b.initial_chi2
