"""The map keeps observations, covisibility and replicas consistent through every kind of change."""

from __future__ import annotations

from collections import Counter

import numpy as np

from hetslam.map import KeyFrame, Map, MapPoint, ScalePyramid


def _kf(kf_id: int, n: int, rng) -> KeyFrame:
    T = np.eye(4)
    T[:3, 3] = rng.normal(size=3) * 0.1
    uv = rng.uniform(0, 600, (n, 2))
    return KeyFrame(kf_id, kf_id, float(kf_id), T, uv, uv.copy(), rng.integers(0, 3, n), rng.uniform(0, 360, n),
                    rng.integers(0, 256, (n, 32), dtype=np.uint8), np.full(n, -1, np.int64))


def _brute_covisibility(m: Map, kf_id: int) -> Counter:
    c: Counter = Counter()
    for pid in m.keyframes[kf_id].tracked_points():
        c.update(m.points[int(pid)].observations.keys())
    c.pop(kf_id, None)
    return c


def _check_consistent(m: Map) -> None:
    for kf in m.keyframes.values():
        for idx in np.flatnonzero(kf.point_ids >= 0):
            assert m.points[int(kf.point_ids[idx])].observations[kf.id] == idx
        assert m.covisibility(kf.id) == _brute_covisibility(m, kf.id)
    for p in m.points.values():
        for k, idx in p.observations.items():
            assert m.keyframes[k].point_ids[idx] == p.id


def _random_map(seed: int = 0, n_kf: int = 6, n_pts: int = 80, n_kp: int = 60) -> Map:
    rng = np.random.default_rng(seed)
    m = Map(ScalePyramid(1.2, 8))
    for k in range(n_kf):
        m.add_keyframe(_kf(k, n_kp, rng))
    for pid in range(n_pts):
        m.add_point(MapPoint(pid, rng.normal(size=3) + [0, 0, 5], rng.integers(0, 256, 32, dtype=np.uint8), 0, 0))
        for k in rng.choice(n_kf, size=rng.integers(2, 5), replace=False):
            free = np.flatnonzero(m.keyframes[int(k)].point_ids < 0)
            m.add_observation(pid, int(k), int(free[0]))
    return m


def test_covisibility_tracks_every_change():
    m = _random_map()
    _check_consistent(m)
    rng = np.random.default_rng(1)
    for step in range(60):
        op = step % 4
        pids = list(m.points)
        if op == 0 and pids:
            p = m.points[int(rng.choice(pids))]
            m.erase_observation(p.id, next(iter(p.observations)))
        elif op == 1 and len(pids) > 2:
            a, b = rng.choice(pids, 2, replace=False)
            m.replace_point(int(a), int(b))
        elif op == 2 and pids:
            m.erase_point(int(rng.choice(pids)))
        elif op == 3 and step == 39:
            m.erase_keyframe(3)
        _check_consistent(m)
    for old in m.replaced:
        assert m.resolve(old) == -1 or m.resolve(old) in m.points


def test_point_with_two_observations_left_is_culled():
    m = _random_map()
    p = next(p for p in m.points.values() if p.n_obs == 3)
    m.erase_observation(p.id, next(iter(p.observations)))
    assert p.id not in m.points and p.id in m.removed_points


def test_replica_follows_updates():
    owner = _random_map(seed=3)
    replica = Map(owner.pyramid)
    replica.apply_update(owner.take_update())
    _check_consistent(replica)
    assert set(replica.points) == set(owner.points)
    pids = list(owner.points)
    owner.replace_point(pids[0], pids[1])
    owner.erase_point(pids[2])
    owner.keyframes[1].T_cw = owner.keyframes[1].T_cw @ np.diag([1, 1, 1, 1.0])
    owner.dirty_kfs.add(1)
    replica.apply_update(owner.take_update())
    _check_consistent(replica)
    assert set(replica.points) == set(owner.points)
    for k in owner.keyframes:
        assert np.array_equal(replica.keyframes[k].point_ids, owner.keyframes[k].point_ids)
        assert replica.covisibility(k) == owner.covisibility(k)
    assert replica.resolve(pids[0]) == owner.resolve(pids[0])


def test_add_keyframe_links_as_one_add_observation_per_keypoint():
    """add_keyframe's batched linking gives the observations, covisibility (with each Counter's key
    order, which most_common's ties follow), parent and change marks of add_observation per keypoint."""
    rng = np.random.default_rng(5)
    batched, single = _random_map(seed=4), _random_map(seed=4)
    pids = np.array(list(batched.points))
    batched.erase_point(int(pids[0]))  # a removed point named by the new keyframe is skipped
    single.erase_point(int(pids[0]))
    kf = _kf(50, 70, rng)
    named = rng.choice(pids, 60)  # repeats: a point named twice keeps its first keypoint
    kf.point_ids[:60] = named
    kf.point_ids[5] = 10**6  # an id the map does not know
    for m in (batched, single):
        m._reset_changes()
    batched.add_keyframe(KeyFrame(**{**kf.__dict__, "point_ids": kf.point_ids.copy()}))
    k2 = KeyFrame(**{**kf.__dict__, "point_ids": np.full(kf.n, -1, np.int64)})
    single.keyframes[k2.id] = k2
    for idx in np.flatnonzero(kf.point_ids >= 0):
        pid = int(kf.point_ids[idx])
        if pid in single.points and k2.id not in single.points[pid].observations:
            single.add_observation(pid, k2.id, int(idx))
    best = single.best_covisibles(k2.id, 1, min_weight=1)
    single.parent[k2.id] = best[0] if best else -1
    single.dirty_kfs.add(k2.id)
    _check_consistent(batched)
    assert np.array_equal(batched.keyframes[50].point_ids, single.keyframes[50].point_ids)
    assert batched.parent == single.parent
    assert batched.dirty_points == single.dirty_points and batched.dirty_kfs == single.dirty_kfs
    for k in single.keyframes:
        assert list(batched.covisibility(k).items()) == list(single.covisibility(k).items())
    for p in single.points.values():
        assert list(batched.points[p.id].observations.items()) == list(p.observations.items())


def _set_associations_per_keypoint(m: Map, kf: KeyFrame, point_ids: np.ndarray) -> None:
    """The per-keypoint form of Map._set_associations: _unlink every changed keypoint's old point, then
    _link every new one."""
    new = np.asarray(point_ids, np.int64).copy()
    changed = np.flatnonzero(new != kf.point_ids)
    for idx in changed:
        p = m.points.get(int(kf.point_ids[idx]))
        if p is not None and p.observations.get(kf.id) == idx:
            m._unlink(p, kf.id)
    for idx in changed:
        p = m.points.get(int(new[idx]))
        if p is None:
            new[idx] = -1
        else:
            m._link(p, kf.id, int(idx))
    kf.point_ids = new


def test_replica_associations_change_as_per_keypoint_links():
    """Replaying updates that move, drop, add and swap keypoint associations (also a point on two
    keypoints) gives the observations and covisibility of per-keypoint _unlink/_link, with each
    Counter's key order (the order most_common breaks ties by)."""
    owner = _random_map(seed=6, n_kf=8, n_pts=120, n_kp=90)
    batched, single = Map(owner.pyramid), Map(owner.pyramid)
    single._set_associations = lambda kf, ids: _set_associations_per_keypoint(single, kf, ids)
    first = owner.take_update()
    batched.apply_update(first)
    single.apply_update(first)
    rng = np.random.default_rng(7)
    for step in range(12):
        for k in rng.choice(list(owner.keyframes), 3, replace=False):
            kf = owner.keyframes[int(k)]
            for idx in rng.choice(kf.n, 8, replace=False):
                pid = int(kf.point_ids[idx])
                if pid >= 0 and rng.random() < 0.5:
                    owner.erase_observation(pid, kf.id)
                else:
                    cand = int(rng.choice(list(owner.points)))
                    if kf.id not in owner.points[cand].observations and kf.point_ids[idx] < 0:
                        owner.add_observation(cand, kf.id, int(idx))
        upd = owner.take_update()
        if step % 4 == 3 and upd.keyframes:  # a point named on two keypoints of one keyframe
            ks = upd.keyframes[0]
            free = np.flatnonzero(ks.point_ids < 0)
            named = np.flatnonzero(ks.point_ids >= 0)
            if len(free) and len(named):
                ks.point_ids[free[0]] = ks.point_ids[named[0]]
        batched.apply_update(upd)
        single.apply_update(upd)
        for k in single.keyframes:
            assert np.array_equal(batched.keyframes[k].point_ids, single.keyframes[k].point_ids)
            assert list(batched.covisibility(k).items()) == list(single.covisibility(k).items())
        assert set(batched._covis) == set(single._covis)
        for p in single.points.values():
            assert list(batched.points[p.id].observations.items()) == list(p.observations.items())
