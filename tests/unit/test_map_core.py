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
