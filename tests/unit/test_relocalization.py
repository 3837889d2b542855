"""Relocalization on a synthetic map with exact ground truth: the pose and the associations come back,
an unrelated frame is refused with a reason, and the keyframe database follows the replica."""

from __future__ import annotations

import numpy as np
import pytest

from hetslam.camera import PinholeCamera
from hetslam.geometry import make_pose, so3_exp
from hetslam.map import KeyFrame, Map, MapPoint, ScalePyramid
from hetslam.tracking.frame import Frame
from hetslam.tracking.relocalization import Relocalizer
from hetslam.vocab import load_default_vocabulary

CAM = PinholeCamera(500.0, 500.0, 319.5, 239.5, 640, 480)
PYR = ScalePyramid(1.2, 8)


def _flip_bits(desc, rng, n_bits=3):
    out = desc.copy()
    for row in out:
        for b in rng.choice(256, n_bits, replace=False):
            row[b // 8] ^= np.uint8(1 << (b % 8))
    return out


def _observe(points, point_desc, point_angle, T_cw, rng, noise_px=0.3):
    """Keypoints of the points visible from T_cw: (index of point, uv, desc, angle)."""
    pc = points @ T_cw[:3, :3].T + T_cw[:3, 3]
    uv = pc[:, :2] / pc[:, 2:3] * 500.0 + [319.5, 239.5]
    vis = np.flatnonzero((pc[:, 2] > 0.1) & (uv[:, 0] > 5) & (uv[:, 0] < 635) & (uv[:, 1] > 5) & (uv[:, 1] < 475))
    uv = uv[vis] + rng.normal(0, noise_px, (len(vis), 2))
    return vis, uv, _flip_bits(point_desc[vis], rng), (point_angle[vis] + rng.normal(0, 2, len(vis))) % 360


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(7)
    n = 400
    points = np.column_stack([rng.uniform(-3, 3, n), rng.uniform(-2, 2, n), rng.uniform(4, 8, n)])
    point_desc = rng.integers(0, 256, (n, 32), dtype=np.uint8)
    point_angle = rng.uniform(0, 360, n)
    m = Map(PYR, run="synthetic")
    for i in range(n):
        m.add_point(MapPoint(1000 + i, points[i], point_desc[i], 0, 0, np.array([0.0, 0.0, 1.0]), 0.5, 50.0))
    poses = {0: np.eye(4), 1: make_pose(so3_exp(np.array([0.0, 0.12, 0.0])), np.array([-0.6, 0.0, 0.1]))}
    for k, T in poses.items():
        vis, uv, desc, angle = _observe(points, point_desc, point_angle, T, rng)
        m.add_keyframe(KeyFrame(k, 10 * k, float(k), T, uv, uv.copy(), np.zeros(len(vis), np.int64), angle, desc,
                                1000 + vis.astype(np.int64)))
    m.parent[0], m.parent[1] = -1, 0
    return m, points, point_desc, point_angle


def _frame(points, point_desc, point_angle, T_cw, rng, clutter=150):
    vis, uv, desc, angle = _observe(points, point_desc, point_angle, T_cw, rng)
    uv = np.vstack([uv, rng.uniform([0, 0], [640, 480], (clutter, 2))])
    desc = np.vstack([desc, rng.integers(0, 256, (clutter, 32), dtype=np.uint8)])
    angle = np.concatenate([angle, rng.uniform(0, 360, clutter)])
    order = rng.permutation(len(uv))
    truth = np.concatenate([1000 + vis, np.full(clutter, -1)])[order]
    return Frame(5, 0.5, uv[order], uv[order].copy(), np.zeros(len(uv), np.int64), angle[order], desc[order]), truth


@pytest.fixture(scope="module")
def reloc():
    return Relocalizer(load_default_vocabulary())


def test_relocalizes_to_the_true_pose_with_the_true_associations(scene, reloc):
    m, points, point_desc, point_angle = scene
    T_true = make_pose(so3_exp(np.array([0.02, -0.05, 0.01])), np.array([0.15, -0.05, 0.08]))
    frame, truth = _frame(points, point_desc, point_angle, T_true, np.random.default_rng(3))
    att = reloc.relocalize(m, CAM, PYR, frame)
    assert att.ok, att
    assert att.inliers >= 50
    dR = frame.T_cw[:3, :3] @ T_true[:3, :3].T
    assert np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1))) < 0.1
    assert np.linalg.norm(frame.center - (-T_true[:3, :3].T @ T_true[:3, 3])) < 0.01
    got = frame.point_ids >= 0
    assert got.sum() >= 50
    assert np.all(frame.point_ids[got] == truth[got])  # every association is a true one


def test_unrelated_frame_is_refused_with_a_reason(scene, reloc):
    m = scene[0]
    rng = np.random.default_rng(11)
    n = 300
    frame = Frame(6, 0.6, rng.uniform(0, 600, (n, 2)), rng.uniform(0, 600, (n, 2)), np.zeros(n, np.int64),
                  rng.uniform(0, 360, n), rng.integers(0, 256, (n, 32), dtype=np.uint8))
    att = reloc.relocalize(m, CAM, PYR, frame)
    assert not att.ok
    assert att.reason
    assert frame.T_cw is None and np.all(frame.point_ids == -1)


def test_database_follows_the_replica(scene):
    m = scene[0]
    r = Relocalizer(load_default_vocabulary())
    r.sync(m)
    assert sorted(r._feat) == [0, 1] and len(r.db) == 2
    m2 = Map(PYR)  # a tracker reset gives a new Map object: the database starts over
    r.sync(m2)
    assert len(r.db) == 0
    r.sync(m)
    kf1 = m.keyframes.pop(1)  # as if culled on the replica
    try:
        r.sync(m)
        assert len(r.db) == 1 and 1 not in r.db
    finally:
        m.keyframes[1] = kf1
