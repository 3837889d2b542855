"""Local mapping's batched point work on a real map (KITTI 07, the first 40 frames mapped in sync):
Map.update_points gives what update_descriptor / update_normal_and_depth give point by point, and
fusion's once-per-target descriptor update what an update after every merge gives."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from hetslam.map import MapPoint
from hetslam.map.persistence import load_map
from hetslam.mapping.fusion import fuse_into

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def real_map(kitti07_map40):
    path, cfg = kitti07_map40
    return load_map(path).map, cfg.camera


def _assert_points_equal(a, b, ids):
    for pid in ids:
        pa, pb = a.points[pid], b.points[pid]
        assert np.array_equal(pa.desc, pb.desc), pid
        np.testing.assert_allclose(pb.normal, pa.normal, rtol=0, atol=1e-12)
        assert pa.ref_kf == pb.ref_kf
        assert pb.max_dist == pytest.approx(pa.max_dist, rel=1e-12)
        assert pb.min_dist == pytest.approx(pa.min_dist, rel=1e-12)


def test_update_points_equals_the_per_point_updates(real_map):
    m0, _ = real_map
    ids = sorted(m0.points)
    assert len(ids) > 1000 and max(p.n_obs for p in m0.points.values()) > 3  # medoids of many sizes
    a = copy.deepcopy(m0)
    for p in a.points.values():  # stale state, so that the updates have something to change
        p.desc, p.normal, p.min_dist, p.max_dist = p.desc ^ 0xFF, -p.normal, 0.0, 0.0
    b = copy.deepcopy(a)
    for pid in ids:
        a.update_normal_and_depth(pid)
        a.update_descriptor(pid)
    b.update_points(ids + [10**9])  # an unknown id is skipped
    _assert_points_equal(a, b, ids)
    assert b.dirty_points >= set(ids)


def test_update_points_with_a_keyframe_gone_from_a_replica(real_map):
    """A replica drops keyframes without touching ref_kf: the batched update falls back as the per-point one."""
    m0, _ = real_map
    a = copy.deepcopy(m0)
    gone = sorted(a.keyframes)[len(a.keyframes) // 2]
    seen = [pid for pid, p in a.points.items() if gone in p.observations]
    a.keyframes.pop(gone)  # observations still name it
    b = copy.deepcopy(a)
    for pid in seen:
        a.update_normal_and_depth(pid)
        a.update_descriptor(pid)
    b.update_points(seen)
    assert seen
    _assert_points_equal(a, b, seen)


def test_fusion_leaves_merged_points_with_fresh_descriptors(real_map):
    """fuse_into updates the descriptors of the points it merged into once at its end: they must be
    the medoids of their final observations, as after updating at every merge."""
    m0, camera = real_map
    m = copy.deepcopy(m0)
    newest = m.keyframes[max(m.keyframes)]
    targets = m.best_covisibles(newest.id, 10)
    # the mapped map is already fused: split observations off into duplicates for fusion to find
    next_id = max(m.points) + 1
    for k in targets:
        split = [p for p in newest.tracked_points().tolist() if m.points[p].n_obs >= 4 and k in m.points[p].observations]
        for pid in split[:15]:
            p, idx = m.points[pid], m.points[pid].observations[k]
            m.erase_observation(pid, k)
            m.add_point(MapPoint(next_id, p.pos.copy(), m.keyframes[k].desc[idx].copy(), k, k, p.normal.copy(),
                                 p.min_dist, p.max_dist))
            m.add_observation(next_id, k, idx)
            next_id += 1
    merged_total = 0
    for k in targets:
        before = set(m.replaced)
        fuse_into(m, m.keyframes[k], [int(p) for p in newest.tracked_points()], camera)
        survivors = {m.resolve(o) for o in set(m.replaced) - before} - {-1}
        merged_total += len(survivors)
        ref = copy.deepcopy(m)
        for pid in survivors:
            ref.update_descriptor(pid)
            assert np.array_equal(ref.points[pid].desc, m.points[pid].desc), pid
    assert merged_total > 0
