"""Culling of recent map points and of redundant keyframes (LocalMapping::MapPointCulling / KeyFrameCulling)."""

from __future__ import annotations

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
    """Erase covisible keyframes whose points are 90 % seen by at least three others at the same or finer scale."""
    erased = []
    for k in the_map.best_covisibles(kf.id):
        if k == first_kf or k == kf.id or k not in the_map.keyframes:
            continue
        cand = the_map.keyframes[k]
        n_points = redundant = 0
        for idx in (cand.point_ids >= 0).nonzero()[0]:
            p = the_map.points.get(int(cand.point_ids[idx]))
            if p is None:
                continue
            n_points += 1
            if p.n_obs <= 3:
                continue
            level = cand.octave[idx]
            seen = 0
            for k2, i2 in p.observations.items():
                if k2 == k or k2 not in the_map.keyframes:
                    continue
                if the_map.keyframes[k2].octave[i2] <= level + 1:
                    seen += 1
                    if seen >= 3:
                        break
            if seen >= 3:
                redundant += 1
        if n_points and redundant > 0.9 * n_points:
            the_map.erase_keyframe(k)
            erased.append(k)
    return erased
