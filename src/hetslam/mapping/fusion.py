"""Duplicate fusion between a keyframe and its neighbours (LocalMapping::SearchInNeighbors, ORBmatcher::Fuse)."""

from __future__ import annotations

import numpy as np

from hetslam.camera import PinholeCamera
from hetslam.features import search_by_projection
from hetslam.map import KeyFrame, Map
from hetslam.map.entities import KeypointsView, grid_of
from hetslam.map.projection import project_points

TH_LOW = 50
FUSE_RADIUS = 3.0


def fuse_into(the_map: Map, kf: KeyFrame, point_ids: list[int], camera: PinholeCamera) -> int:
    """Project points into kf; a match on a keypoint that has a point merges the two, else adds an observation."""
    points, me = the_map.points, kf.id
    ids = [p for p in dict.fromkeys(point_ids) if (q := points.get(p)) is not None and me not in q.observations]
    if not ids:
        return 0
    pyr = the_map.pyramid
    arr = the_map.point_arrays(ids)
    proj = project_points(arr["pos"], kf.T_cw, camera, pyr, arr["normal"], arr["min_dist"], arr["max_dist"])
    vis = np.flatnonzero(proj.visible)
    if len(vis) == 0:
        return 0
    level = proj.level[vis]
    match, _ = search_by_projection(proj.uv[vis], FUSE_RADIUS * pyr.scale_factors[level], level - 1, level,
                                    arr["desc"][vis], KeypointsView(kf), None, th=TH_LOW,
                                    grid=grid_of(kf, camera.image_bounds()))
    q_all, idx_all = vis[match >= 0], match[match >= 0]
    err2 = np.sum((proj.uv[q_all] - kf.uvu[idx_all]) ** 2, axis=1)
    close = ~(err2 * pyr.inv_level_sigma2[kf.octave[idx_all]] > 5.99)  # ORB-SLAM2's chi2 test, one array
    # The merges stay sequential (one may remove or re-observe the point of a later match, as in
    # ORB-SLAM2's loop). Only the merged points' descriptors wait until the end: nothing in the loop
    # reads a descriptor (arr was gathered before), so the result is that of updating after each merge.
    merged: list[int] = []
    fused = 0
    for q, idx in zip(q_all[close].tolist(), idx_all[close].tolist()):
        pid = the_map.resolve(int(arr["ids"][q]))
        if pid < 0 or kf.id in the_map.points[pid].observations:
            continue
        other = int(kf.point_ids[idx])
        if other >= 0 and other in the_map.points:
            if other == pid:
                continue
            # keep the point seen more often (ORB-SLAM2)
            if the_map.points[pid].n_obs > the_map.points[other].n_obs:
                the_map.replace_point(other, pid, update_descriptor=False)
                merged.append(pid)
            else:
                the_map.replace_point(pid, other, update_descriptor=False)
                merged.append(other)
        else:
            the_map.add_observation(pid, kf.id, int(idx))
        fused += 1
    the_map.update_descriptors(merged)  # those merged away since are skipped
    return fused


def search_in_neighbours(the_map: Map, kf: KeyFrame, camera: PinholeCamera) -> int:
    targets: list[int] = []
    for k in the_map.best_covisibles(kf.id, 20):
        if k not in targets:
            targets.append(k)
        for k2 in the_map.best_covisibles(k, 5):
            if k2 != kf.id and k2 not in targets:
                targets.append(k2)
    fused = 0
    for k in targets:
        fused += fuse_into(the_map, the_map.keyframes[k], kf.tracked_points().tolist(), camera)  # merges change them
    candidates: list[int] = []
    for k in targets:
        if k in the_map.keyframes:
            candidates.extend(the_map.keyframes[k].tracked_points().tolist())
    fused += fuse_into(the_map, kf, candidates, camera)
    the_map.update_points(kf.tracked_points())
    return fused
