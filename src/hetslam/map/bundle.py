"""Bundle adjustment of part of a map, written back into it (ORB-SLAM2's local and global BA glue)."""

from __future__ import annotations

import numpy as np

from hetslam.camera import PinholeCamera
from hetslam.map.map import Map
from hetslam.optimize import bundle_adjust


def optimize_map(the_map: Map, camera: PinholeCamera, fixed: set[int], iterations: int, kf_subset=None,
                 robust: bool = True, remove_outliers: bool = True) -> int:
    """Bundle-adjust keyframes (kf_subset or all) and their points; write results back; drop outlier observations.

    Keyframes that observe the points but are outside kf_subset are held fixed (ORB-SLAM2's local BA).
    Returns the number of outlier observations removed.
    """
    local = set(the_map.keyframes) if kf_subset is None else set(kf_subset)
    pts: dict[int, np.ndarray] = {}
    for k in local:
        for pid in the_map.keyframes[k].tracked_points():
            pts.setdefault(int(pid), the_map.points[int(pid)].pos)
    kf_obs, pt_obs, uvs, inv_s2 = [], [], [], []
    fixed_all = set(fixed)
    for pid in pts:
        for k, idx in the_map.points[pid].observations.items():
            kf = the_map.keyframes.get(k)
            if kf is None:
                continue
            if k not in local:
                fixed_all.add(k)
            kf_obs.append(k)
            pt_obs.append(pid)
            uvs.append(kf.uvu[idx])
            inv_s2.append(the_map.pyramid.inv_level_sigma2[int(kf.octave[idx])])
    if not kf_obs:
        return 0
    involved = set(kf_obs)
    poses = {k: the_map.keyframes[k].T_cw for k in involved}
    result = bundle_adjust(
        poses,
        fixed_all & involved,
        pts,
        (np.array(kf_obs), np.array(pt_obs), np.array(uvs, float).reshape(-1, 2), np.array(inv_s2)),
        camera.K,
        iterations=iterations,
        robust=robust,
    )
    for k, T in result.poses.items():
        if k not in fixed_all and k in the_map.keyframes:
            the_map.keyframes[k].T_cw = np.asarray(T, float)
            the_map.dirty_kfs.add(k)
    for pid, xyz in result.points.items():
        if pid in the_map.points:
            the_map.points[pid].pos = np.asarray(xyz, float)
            the_map.dirty_points.add(pid)
    removed = 0
    if remove_outliers:
        for j in np.flatnonzero(result.outlier_obs):
            pid, k = int(pt_obs[j]), int(kf_obs[j])
            if pid in the_map.points and k in the_map.points[pid].observations:
                the_map.erase_observation(pid, k)
                removed += 1
    the_map.update_normals_and_depths(pts)  # skips the points the outlier removal culled
    return removed
