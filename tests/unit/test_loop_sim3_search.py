"""SearchBySim3 (ORB-SLAM2 ORBmatcher::SearchBySim3) on a synthetic pair of keyframes with a known Sim(3)."""

import numpy as np
import pytest

from hetslam.camera import PinholeCamera
from hetslam.errors import DegenerateGeometryError
from hetslam.features import FeatureGrid, Keypoints
from hetslam.geometry import so3_exp
from hetslam.loop.sim3_search import Sim3SearchSide, search_by_sim3

CAM = PinholeCamera(fx=500.0, fy=500.0, cx=319.5, cy=239.5, width=640, height=480)
SCALES = 1.2 ** np.arange(8)


def keyframe(uv, desc):
    n = len(uv)
    kp = Keypoints(uv=uv, octave=np.zeros(n, np.int64), angle=np.zeros(n), response=np.ones(n), size=np.full(n, 31.0),
                   desc=desc)
    return kp, FeatureGrid(uv, kp.octave, CAM.image_bounds())


def project(P):
    return P[:, :2] / P[:, 2:] * 500.0 + [319.5, 239.5]


@pytest.fixture
def pair():
    """150 points seen by both cameras; X2 = s R X1 + t with s = 1.1 (the keyframes' scales differ by 10 %)."""
    rng = np.random.default_rng(0)
    s, R, t = 1.1, so3_exp(np.array([0.02, 0.15, -0.01])), np.array([0.3, 0.05, 0.2])
    X1 = np.column_stack([rng.uniform(-1.5, 1.5, 300), rng.uniform(-1, 1, 300), rng.uniform(3, 6, 300)])
    X2 = s * X1 @ R.T + t
    inside = [np.all((uv > [10, 10]) & (uv < [630, 470]), axis=1) for uv in (project(X1), project(X2))]
    keep = np.flatnonzero(inside[0] & inside[1])[:150]  # seen by both cameras
    X1, X2 = X1[keep], X2[keep]
    desc = rng.integers(0, 256, (150, 32), dtype=np.uint8)
    # keypoints of keyframe 2 in another order, with 0.3 px of noise and descriptors a few bits off
    order = rng.permutation(150)
    noisy = desc[order].copy()
    noisy[:, 0] ^= 0b101
    kp1, g1 = keyframe(project(X1) + rng.normal(0, 0.3, (150, 2)), desc)
    kp2, g2 = keyframe(project(X2[order]) + rng.normal(0, 0.3, (150, 2)), noisy)
    dist = np.linalg.norm(X1, axis=1)
    side1 = Sim3SearchSide(np.arange(150), X1, desc, dist / 1.2 ** 7, dist, kp1, g1)
    d2 = np.linalg.norm(X2[order], axis=1)
    side2 = Sim3SearchSide(np.arange(150), X2[order], noisy, d2 / 1.2 ** 7, d2, kp2, g2)
    return (s, R, t), side1, side2, order


def test_finds_every_true_match_both_ways_and_skips_matched_ones(pair):
    (s, R, t), side1, side2, order = pair
    inv = np.argsort(order)  # keypoint of kf2 holding point i of kf1
    m1, m2 = np.zeros(150, bool), np.zeros(150, bool)
    m1[:40], m2[inv[:40]] = True, True  # the RANSAC inliers, already matched
    k1, k2 = search_by_sim3(side1, side2, s, R, t, CAM, SCALES, m1, m2)
    assert sorted(k1) == list(range(40, 150))
    np.testing.assert_array_equal(k2, inv[k1])


def test_a_wrong_sim3_finds_nothing_and_a_one_way_match_is_not_kept(pair):
    (s, R, t), side1, side2, order = pair
    none = np.zeros(150, bool)
    k1, _ = search_by_sim3(side1, side2, s, so3_exp(np.array([0.0, 0.1, 0.0])) @ R, t, CAM, SCALES, none, none)
    assert len(k1) == 0  # 6 degrees off: every projection lands far outside the 7.5 px window
    # keyframe 2's points that cannot be seen back in keyframe 1 (moved far away) break mutuality
    moved = Sim3SearchSide(side2.kp, side2.X * [1, 1, 50], side2.desc, side2.min_dist, side2.max_dist,
                           side2.keypoints, side2.grid)
    k1, _ = search_by_sim3(side1, moved, s, R, t, CAM, SCALES, none, none)
    assert len(k1) == 0


def test_bad_similarity_is_an_error(pair):
    _, side1, side2, _ = pair
    none = np.zeros(150, bool)
    with pytest.raises(DegenerateGeometryError, match="positive scale"):
        search_by_sim3(side1, side2, 0.0, np.eye(3), np.zeros(3), CAM, SCALES, none, none)
