"""Bundle adjustment of part of a map, written back into it (ORB-SLAM2's local and global BA glue)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from hetslam.camera import PinholeCamera
from hetslam.map.map import Map
from hetslam.optimize import bundle_adjust


def _gather_observations(the_map: Map, pids: list[int]):
    """(kf_ids, pt_ids, uv (K,2) undistorted, octave) of every observation of the points by a keyframe
    still in the map. The observation dicts are walked once in Python; the keypoint rows are then read
    per keyframe with one fancy index each instead of one row at a time."""
    keyframes, points = the_map.keyframes, the_map.points
    kf_obs, idx_obs, pt_obs = [], [], []
    for pid in pids:
        o = points[pid].observations
        kf_obs.extend(o)
        idx_obs.extend(o.values())
        pt_obs.extend([pid] * len(o))
    kf_arr = np.array(kf_obs, np.int64)
    idx_arr = np.array(idx_obs, np.int64)
    pt_arr = np.array(pt_obs, np.int64)
    keep = np.isin(kf_arr, np.fromiter(keyframes, np.int64, len(keyframes)))
    kf_arr, idx_arr, pt_arr = kf_arr[keep], idx_arr[keep], pt_arr[keep]
    uv = np.empty((len(kf_arr), 2), np.float64)
    octave = np.empty(len(kf_arr), np.int64)
    order = np.argsort(kf_arr, kind="stable")
    kfs, starts = np.unique(kf_arr[order], return_index=True)
    for k, rows in zip(kfs.tolist(), np.split(order, starts[1:])):
        kf = keyframes[k]
        uv[rows] = kf.uvu[idx_arr[rows]]
        octave[rows] = kf.octave[idx_arr[rows]]
    return kf_arr, pt_arr, uv, octave


def optimize_map(the_map: Map, camera: PinholeCamera, fixed: set[int], iterations: int, kf_subset=None,
                 robust: bool = True, remove_outliers: bool = True,
                 should_stop: Callable[[], bool] | None = None, solver: str = "gtsam") -> int:
    """Bundle-adjust keyframes (kf_subset or all) and their points; write results back; drop outlier observations.

    Keyframes that observe the points but are outside kf_subset are held fixed (ORB-SLAM2's local BA).
    should_stop (ORB-SLAM2's pbStopFlag): asked between LM iterations; when it stops the run, the result
    so far is written back and its outliers dropped, and if it stopped the run before its first
    iteration, the map is left as it was. solver: bundle_adjust's (gtsam | schur).
    Returns the number of outlier observations removed.
    """
    keyframes, points = the_map.keyframes, the_map.points
    local = set(keyframes) if kf_subset is None else set(kf_subset)
    tracked = [keyframes[k].tracked_points() for k in local]
    pids = np.unique(np.concatenate(tracked)).tolist() if tracked else []
    if not pids:
        return 0
    kf_obs, pt_obs, uv, octave = _gather_observations(the_map, pids)
    if not len(kf_obs):
        return 0
    involved = set(kf_obs.tolist())
    fixed_all = set(fixed) | (involved - local)
    poses = {k: keyframes[k].T_cw for k in involved}
    result = bundle_adjust(
        poses,
        fixed_all & involved,
        {pid: points[pid].pos for pid in pids},
        (kf_obs, pt_obs, uv, the_map.pyramid.inv_level_sigma2[octave]),
        camera.K,
        iterations=iterations,
        robust=robust,
        should_stop=should_stop,
        solver=solver,
    )
    if result.stopped and result.iterations == 0:
        return 0
    for k, T in result.poses.items():
        if k not in fixed_all and k in keyframes:
            keyframes[k].T_cw = np.asarray(T, float)
            the_map.dirty_kfs.add(k)
    for pid, xyz in result.points.items():
        p = points.get(pid)
        if p is not None:
            p.pos = xyz
    the_map.dirty_points.update(pid for pid in result.points if pid in points)
    removed = 0
    if remove_outliers:
        for j in np.flatnonzero(result.outlier_obs).tolist():
            pid, k = int(pt_obs[j]), int(kf_obs[j])
            if pid in points and k in points[pid].observations:
                the_map.erase_observation(pid, k)
                removed += 1
    the_map.update_normals_and_depths(pids)  # skips the points the outlier removal culled
    return removed
