"""Map.point_arrays served from the columnar PointTable gives what the MapPoint objects hold, through
every kind of change: owner-side edits marked dirty, culling, merging, and replica updates."""

from __future__ import annotations

import numpy as np
import pytest

from hetslam.map import Map

from test_map_core import _random_map


def _from_objects(m: Map, ids) -> dict[str, np.ndarray]:
    pts = [m.points[int(i)] for i in ids]
    return {"ids": np.array([p.id for p in pts], np.int64), "pos": np.array([p.pos for p in pts]).reshape(-1, 3),
            "desc": np.array([p.desc for p in pts], np.uint8).reshape(-1, 32),
            "normal": np.array([p.normal for p in pts]).reshape(-1, 3),
            "min_dist": np.array([p.min_dist for p in pts]), "max_dist": np.array([p.max_dist for p in pts])}


def _check(m: Map, rng) -> None:
    ids = np.array(sorted(m.points), np.int64)
    ids = rng.permutation(np.concatenate([ids, ids[: len(ids) // 3]]))  # any order, repeats allowed
    got, want = m.point_arrays(ids), _from_objects(m, ids)
    for key in want:
        np.testing.assert_array_equal(got[key], want[key], err_msg=key)


def test_owner_changes_reach_the_table():
    m = _random_map(seed=3)
    m.enable_point_table()
    rng = np.random.default_rng(0)
    _check(m, rng)
    for step in range(40):
        pids = sorted(m.points)
        pid = int(rng.choice(pids))
        op = step % 5
        if op == 0:  # a BA-style write, marked dirty as every change must be
            m.points[pid].pos = m.points[pid].pos + rng.normal(size=3)
            m.dirty_points.add(pid)
        elif op == 1:
            m.points[pid].normal = rng.normal(size=3)
            m.points[pid].min_dist = float(step)
            m.dirty_points.add(pid)
        elif op == 2:
            m.erase_point(pid)
        elif op == 3 and len(pids) > 1:
            m.replace_point(pid, int(rng.choice([p for p in pids if p != pid])))
        else:
            m.update_descriptor(pid)
        if step % 7 == 0:
            m.take_update()  # the marks move on: the table must not lose them
        _check(m, rng)


def test_replica_table_follows_updates():
    owner = _random_map(seed=5)
    replica = Map(owner.pyramid)
    replica.enable_point_table()
    replica.apply_update(owner.take_update())
    rng = np.random.default_rng(1)
    _check(replica, rng)
    for step in range(6):
        for pid in [int(p) for p in rng.choice(sorted(owner.points), 5, replace=False)]:
            owner.points[pid].pos = owner.points[pid].pos * 1.5
            owner.points[pid].max_dist = float(step + 1)
            owner.dirty_points.add(pid)
        owner.erase_point(int(rng.choice(sorted(owner.points))))
        replica.apply_update(owner.take_update())
        _check(replica, rng)
        assert set(replica.points) == set(owner.points)


def test_unknown_point_is_an_error():
    m = _random_map(seed=2)
    m.enable_point_table()
    with pytest.raises(KeyError):
        m.point_arrays([10**9])


def test_sorted_index_kept_by_inserts_and_deletes_equals_a_fresh_sort():
    """The table's id index, kept sorted by inserting new ids and deleting dropped ones, is the one a
    sort of the live rows gives, through writes of new and known points and drops (the rows freed by a
    drop stay unused, ids come back)."""
    from hetslam.map.entities import MapPoint
    from hetslam.map.point_table import PointTable

    rng = np.random.default_rng(3)
    t = PointTable()

    def pt(i):
        return MapPoint(int(i), rng.normal(size=3), rng.integers(0, 256, 32, dtype=np.uint8), 0, 0, rng.normal(size=3),
                        float(i), float(i) + 1.0)

    for step in range(30):
        t.write([pt(i) for i in rng.choice(400, 25, replace=False)])  # new ids and known ones, any order
        t._drop(rng.choice(400, 10, replace=False))  # some not in the table
        kept = t._sorted
        t._sorted = None
        fresh = t._index()
        np.testing.assert_array_equal(kept[0], fresh[0])
        np.testing.assert_array_equal(kept[1], fresh[1])
    live = t.ids[: t._n][t.ids[: t._n] >= 0]
    rows = t._lookup(live)
    np.testing.assert_array_equal(t.ids[rows], live)
    np.testing.assert_array_equal(t.min_dist[rows], live.astype(float))
