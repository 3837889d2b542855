"""LoopCloser bookkeeping on small synthetic maps: the ORB-SLAM2 gating rules, the database following
the map, per-block timings, and the point matcher used for the Sim(3) (the full loop is tested on the
simulator in tests/integration/test_loop_closing_sim.py)."""

from __future__ import annotations

import numpy as np
import pytest

from hetslam.camera import PinholeCamera
from hetslam.map import KeyFrame, Map, MapPoint, ScalePyramid
from hetslam.loop.loop_closer import LoopCloser, point_matches
from hetslam.vocab import load_default_vocabulary

CAM = PinholeCamera(500.0, 500.0, 319.5, 239.5, 640, 480)


def _kf(k, desc, angle, rng):
    n = len(desc)
    uv = rng.uniform(0, 600, (n, 2))
    return KeyFrame(k, k, float(k), np.eye(4), uv, uv.copy(), np.zeros(n, np.int64), angle, desc,
                    np.full(n, -1, np.int64))


def _map(n_kf, rng):
    m = Map(ScalePyramid(1.2, 8))
    for k in range(n_kf):
        m.add_keyframe(_kf(k, rng.integers(0, 256, (80, 32), dtype=np.uint8), rng.uniform(0, 360, 80), rng))
    for pid in range(100, 160):
        m.add_point(MapPoint(pid, rng.normal(size=3) + [0, 0, 5], rng.integers(0, 256, 32, dtype=np.uint8), 0, 0))
        for k in rng.choice(n_kf, size=3, replace=False):
            m.add_observation(pid, int(k), int(np.flatnonzero(m.keyframes[int(k)].point_ids < 0)[0]))
    return m


@pytest.fixture(scope="module")
def vocab():
    return load_default_vocabulary()


def test_small_map_is_not_searched_but_enters_the_database(vocab):
    m = _map(6, np.random.default_rng(0))
    lc = LoopCloser(CAM, vocab)
    for k in sorted(m.keyframes)[2:]:
        assert lc.process(m, k, first_kf=0) is False
    assert len(lc.db) == 6  # the two initial keyframes were synced in, the others added as processed
    assert not lc.loops
    assert all("candidate_detection" in t and "compute_sim3" not in t for t in lc.timings)
    assert all(t["loop_closing_total"] == pytest.approx(t["candidate_detection"]) for t in lc.timings)


def test_database_drops_culled_keyframes_and_restarts_on_a_new_map(vocab):
    rng = np.random.default_rng(1)
    m = _map(12, rng)
    lc = LoopCloser(CAM, vocab)
    lc.process(m, 11, first_kf=0)
    assert len(lc.db) == 12
    m.erase_keyframe(5)
    lc.process(m, 10, first_kf=0)
    assert 5 not in lc.db and len(lc.db) == 11
    other = _map(3, rng)
    lc.process(other, 2, first_kf=0)
    assert len(lc.db) == 3  # a reset map: the old keyframes are gone from the database


def test_point_matches_pairs_identical_descriptors_and_respects_rotation():
    rng = np.random.default_rng(2)
    desc = rng.integers(0, 256, (50, 32), dtype=np.uint8)
    angle = rng.uniform(0, 360, 50)
    a = _kf(0, desc, angle, rng)
    perm = rng.permutation(50)
    b = _kf(1, desc[perm], (angle[perm] + 30.0) % 360, rng)  # the same features, image rotated by 30 degrees
    valid = np.ones(50, bool)
    i1, i2 = point_matches(a, b, valid, valid)
    assert len(i1) == 50 and np.all(perm[i2] == i1)
    valid_b = np.zeros(50, bool)
    valid_b[:10] = True
    i1, i2 = point_matches(a, b, valid, valid_b)
    assert set(i2) <= set(range(10)) and len(i1) == 10
