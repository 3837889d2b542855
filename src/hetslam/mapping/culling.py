"""Culling of recent map points and of redundant keyframes (LocalMapping::MapPointCulling / KeyFrameCulling)."""

from __future__ import annotations

import numpy as np

from hetslam.map import KeyFrame, Map

MIN_FOUND_RATIO = 0.25
MIN_OBS_MONO = 2


def cull_recent_points(the_map: Map, recent: dict[int, int], current_kf: int) -> int:
    """recent: point id -> id of the keyframe that created it. Returns the number of points culled."""
    culled = 0
    for pid, born in list(recent.items()):
        p = the_map.points.get(pid)
        if p is None:
            del recent[pid]
            continue
        age = current_kf - born
        if p.found_ratio() < MIN_FOUND_RATIO or (age >= 2 and p.n_obs <= MIN_OBS_MONO):
            the_map.erase_point(pid)
            del recent[pid]
            culled += 1
        elif age >= 3:
            del recent[pid]  # survived its probation
    return culled


def cull_keyframes(the_map: Map, kf: KeyFrame, first_kf: int) -> list[int]:
    """Erase covisible keyframes whose points are 90 % seen by at least three others at the same or finer scale.

    Candidates are judged one after another, each on the map the erasures before it left (as
    ORB-SLAM2: erasing a keyframe lowers its points' observation counts); within a candidate the
    count over its points is array code (redundant_points)."""
    erased = []
    for k in the_map.best_covisibles(kf.id):
        if k == first_kf or k == kf.id or k not in the_map.keyframes:
            continue
        n_points, redundant = redundant_points(the_map, k)
        if n_points and redundant > 0.9 * n_points:
            the_map.erase_keyframe(k)
            erased.append(k)
    return erased


def redundant_points(the_map: Map, k: int) -> tuple[int, int]:
    """(points of keyframe k, those of them with more than three observations that at least three
    other keyframes see at octave <= its octave in k + 1, as ORB-SLAM2 KeyFrameCulling)."""
    cand = the_map.keyframes[k]
    at = np.flatnonzero(cand.point_ids >= 0)
    points = the_map.points
    objs = [points.get(p) for p in cand.point_ids[at].tolist()]
    n_points = sum(p is not None for p in objs)
    # only points with more than three observations can be redundant: the others need no gather
    many = [(p.id, lv) for p, lv in zip(objs, cand.octave[at].tolist()) if p is not None and len(p.observations) > 3]
    if not many:
        return n_points, 0
    level_of = dict(many)
    pts, counts, obs_kf, obs_idx = the_map.observation_arrays(level_of)
    level = np.array([level_of[p.id] for p in pts], np.int64)
    owner = np.repeat(np.arange(len(pts)), counts)
    octave = the_map.keyframe_rows(obs_kf, obs_idx, "octave")
    seen_by = (obs_kf != k) & (octave <= level[owner] + 1)
    seen = np.bincount(owner[seen_by], minlength=len(pts))
    return n_points, int(np.sum(seen >= 3))
