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
    ids = [p for p in dict.fromkeys(point_ids) if p in the_map.points and kf.id not in the_map.points[p].observations]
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
    fused = 0
    for q, idx in zip(vis[match >= 0], match[match >= 0]):
        err2 = float(np.sum((proj.uv[q] - kf.uvu[idx]) ** 2))
        if err2 * pyr.inv_level_sigma2[kf.octave[idx]] > 5.99:
            continue
        pid = the_map.resolve(int(arr["ids"][q]))
        if pid < 0 or kf.id in the_map.points[pid].observations:
            continue
        other = int(kf.point_ids[idx])
        if other >= 0 and other in the_map.points:
            if other == pid:
                continue
            # keep the point seen more often (ORB-SLAM2)
            if the_map.points[pid].n_obs > the_map.points[other].n_obs:
                the_map.replace_point(other, pid)
            else:
                the_map.replace_point(pid, other)
        else:
            the_map.add_observation(pid, kf.id, int(idx))
        fused += 1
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
        fused += fuse_into(the_map, the_map.keyframes[k], [int(p) for p in kf.tracked_points()], camera)
    candidates: list[int] = []
    for k in targets:
        if k in the_map.keyframes:
            candidates.extend(int(p) for p in the_map.keyframes[k].tracked_points())
    fused += fuse_into(the_map, kf, candidates, camera)
    for pid in kf.tracked_points():
        pid = int(pid)
        if pid in the_map.points:
            the_map.update_descriptor(pid)
            the_map.update_normal_and_depth(pid)
    return fused
