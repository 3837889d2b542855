"""The global bundle adjustment after a loop, in three steps so that it can run beside local mapping
(ORB-SLAM2 LoopClosing::RunGlobalBundleAdjustment):

1. `global_ba_problem(map, fixed)`: a copy of every keyframe pose, map point and observation, taken
   with the map held (the same problem hetslam.map.bundle.optimize_map builds for kf_subset=None);
2. `solve_global_ba(problem, camera, iterations)`: GTSAM on that copy, the map not held, so local
   mapping goes on meanwhile. As ORB-SLAM2's Optimizer::GlobalBundleAdjustemnt(map, 10, stop,
   loopKF, bRobust=false): one LM run of `iterations`, no robust kernel, no second pass without
   outliers (that is the local BA's and the initial map's; a kernel here would down-weight the
   residuals the loop correction left at the junction, which are what the global BA is for);
3. `merge_global_ba(map, problem, result)`: with the map held and local mapping stopped, the result
   is written back as ORB-SLAM2 merges it: the optimized keyframes take their new poses; keyframes
   created after the copy get the correction through the spanning tree (from the roots down, a child
   that was not optimized: T_child_w = T_child_parent (its current pose relative to its parent) x
   the parent's corrected pose); optimized points take their new positions; points created after the
   copy follow their reference keyframe (x' = T_rw(corrected)^-1 T_rw(before) x). No observation is
   erased (ORB-SLAM2's global BA flags none; the local BAs that follow cull outliers as always).

The sync mode runs the three steps back to back (LoopCloser.process), the concurrent modes with local
mapping going on between them (hetslam.system.loop_thread).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from hetslam.camera import PinholeCamera
from hetslam.map.map import Map
from hetslam.optimize import BAResult, bundle_adjust


@dataclass
class GlobalBAProblem:
    poses: dict[int, np.ndarray]    # T_cw of every keyframe with an observation, at the copy
    fixed: set[int]
    points: dict[int, np.ndarray]   # positions at the copy
    kf_obs: np.ndarray              # (K,) observation keyframe ids
    pt_obs: np.ndarray              # (K,) observation point ids
    uv: np.ndarray                  # (K,2) undistorted keypoints
    inv_sigma2: np.ndarray          # (K,)


@dataclass
class GlobalBAMerge:
    optimized_keyframes: int
    propagated_keyframes: int       # created after the copy: corrected through the spanning tree
    optimized_points: int
    propagated_points: int          # created after the copy: corrected with their reference keyframe
    outliers_flagged: int           # observations with chi2 > 5.991 or behind the camera at the end (kept)


def global_ba_problem(the_map: Map, fixed: set[int]) -> GlobalBAProblem | None:
    """Copy of the whole map's BA problem (None when no keyframe observes a point)."""
    pts: dict[int, np.ndarray] = {}
    for kf in the_map.keyframes.values():
        for pid in kf.tracked_points():
            pts.setdefault(int(pid), the_map.points[int(pid)].pos.copy())
    kf_obs, pt_obs, uvs, inv_s2 = [], [], [], []
    for pid in pts:
        for k, idx in the_map.points[pid].observations.items():
            kf = the_map.keyframes.get(k)
            if kf is None:
                continue
            kf_obs.append(k)
            pt_obs.append(pid)
            uvs.append(kf.uvu[idx])
            inv_s2.append(the_map.pyramid.inv_level_sigma2[int(kf.octave[idx])])
    if not kf_obs:
        return None
    involved = set(kf_obs)
    return GlobalBAProblem({k: the_map.keyframes[k].T_cw.copy() for k in involved}, set(fixed) & involved, pts,
                           np.array(kf_obs), np.array(pt_obs), np.array(uvs, float).reshape(-1, 2), np.array(inv_s2))


def solve_global_ba(problem: GlobalBAProblem, camera: PinholeCamera, iterations: int,
                    should_stop=None) -> BAResult:
    """Optimizer::GlobalBundleAdjustemnt(..., bRobust=false) on the copy: one LM run, no kernel (module doc).
    should_stop: asked between iterations (ORB-SLAM2's mbStopGBA: a new loop makes this result moot)."""
    return bundle_adjust(problem.poses, problem.fixed, problem.points,
                         (problem.kf_obs, problem.pt_obs, problem.uv, problem.inv_sigma2), camera.K,
                         iterations=iterations, robust=False, second_pass_iterations=0, should_stop=should_stop)


def merge_global_ba(the_map: Map, problem: GlobalBAProblem, result: BAResult) -> GlobalBAMerge:
    """Write a global BA result into the map as RunGlobalBundleAdjustment does (module doc, step 3).
    The caller holds the map and has local mapping stopped."""
    before = {k: kf.T_cw.copy() for k, kf in the_map.keyframes.items()}
    corrected = {k: np.asarray(result.poses[k], float) for k in the_map.keyframes
                 if k in result.poses and k not in problem.fixed}
    n_opt = len(corrected)
    for k in the_map.keyframes:
        if k in problem.fixed:
            corrected[k] = before[k]
    # keyframes created after the copy: down the spanning tree from the roots (mvpKeyFrameOrigins)
    children: dict[int, list[int]] = {}
    for c, p in the_map.parent.items():
        if c in the_map.keyframes:
            children.setdefault(p, []).append(c)
    roots = sorted(k for k in the_map.keyframes if the_map.parent.get(k, -1) not in the_map.keyframes)
    todo = deque(roots)
    for r in roots:
        corrected.setdefault(r, before[r])  # a root outside the problem has nothing to follow
    n_prop = 0
    while todo:
        k = todo.popleft()
        for c in sorted(children.get(k, ())):
            if c not in corrected:
                T_cp = before[c] @ np.linalg.inv(before[k])
                corrected[c] = T_cp @ corrected[k]
                n_prop += 1
            todo.append(c)
    for k, T in corrected.items():
        if not np.array_equal(T, before[k]):
            the_map.keyframes[k].T_cw = T
            the_map.dirty_kfs.add(k)
    # points: optimized ones take the result; the others follow their reference keyframe
    n_pts_opt = n_pts_prop = 0
    moved = []
    for pid, p in the_map.points.items():
        if pid in result.points and pid in problem.points:
            p.pos = np.asarray(result.points[pid], float)
            n_pts_opt += 1
        else:
            r = p.ref_kf if p.ref_kf in the_map.keyframes else next((k for k in p.observations if k in the_map.keyframes), None)
            if r is None or r not in corrected or np.array_equal(corrected[r], before[r]):
                continue
            x_c = before[r][:3, :3] @ p.pos + before[r][:3, 3]
            T_wr = np.linalg.inv(corrected[r])
            p.pos = T_wr[:3, :3] @ x_c + T_wr[:3, 3]
            n_pts_prop += 1
        moved.append(pid)
    the_map.dirty_points.update(moved)
    for pid in moved:
        the_map.update_normal_and_depth(pid)
    return GlobalBAMerge(n_opt, n_prop, n_pts_opt, n_pts_prop, int(np.count_nonzero(result.outlier_obs)))


__all__ = ["GlobalBAMerge", "GlobalBAProblem", "global_ba_problem", "merge_global_ba", "solve_global_ba"]
