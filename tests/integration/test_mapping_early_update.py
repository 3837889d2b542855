"""The mapper's early update (LocalMapper.early_update, on where tracking runs beside mapping): each
keyframe's new points go out in a MapUpdate before its local BA, the keyframe's own update follows,
and a replica that applies both ends in the same state as one that applies only the usual update —
shown on real KITTI frames in sync mode, where the two runs are repeatable frame for frame."""

from __future__ import annotations

import numpy as np
import pytest

from hetslam.io import load_settings, open_dataset
from hetslam.map import MapUpdate
from hetslam.system.run import resolve_settings
from hetslam.system.slam import SlamSystem
from hetslam.system.components import SlamOptions

pytestmark = pytest.mark.slow
FRAMES = 30


def _run(kitti07, early: bool):
    ds = open_dataset(kitti07)
    cfg = load_settings(resolve_settings(kitti07, "KITTI04-12")).with_image_size(*ds.image_size)
    system = SlamSystem(cfg, mode="sync", options=SlamOptions(loop_closing=False, relocalization=False))
    system.mapper.early_update = early
    sent: list[MapUpdate] = []
    emit = system.mapper.emit

    def record(upd):
        sent.append(upd)
        emit(upd)

    system.mapper.emit = record
    for frame, _ in zip(ds, range(FRAMES)):
        system.process(frame.index, frame.timestamp, frame.image)
    system.finish()
    return system, sent


@pytest.fixture(scope="module")
def runs(kitti07):
    return {early: _run(kitti07, early) for early in (False, True)}


def test_new_points_go_out_before_the_keyframe_is_done(runs):
    _, sent = runs[True]
    done = [u.processed_keyframe for u in sent if u.processed_keyframe >= 0]
    assert len(done) >= 5
    for i, upd in enumerate(sent):
        if upd.processed_keyframe < 0:
            continue
        early = sent[i - 1]
        assert early.processed_keyframe == -1, "no early update before a keyframe's own"
        born = [p.id for p in early.points if p.first_kf == upd.processed_keyframe]
        assert born, f"keyframe {upd.processed_keyframe}: the early update carries none of its new points"


def test_the_replica_ends_as_without_the_early_update(runs):
    plain, _ = runs[False]
    early, _ = runs[True]
    assert [r.state for r in plain.records] == [r.state for r in early.records]
    a, b = plain.tracker.map, early.tracker.map
    assert sorted(a.keyframes) == sorted(b.keyframes) and sorted(a.points) == sorted(b.points)
    for pid in a.points:
        np.testing.assert_array_equal(a.points[pid].pos, b.points[pid].pos)
        np.testing.assert_array_equal(a.points[pid].desc, b.points[pid].desc)
    for k in a.keyframes:
        np.testing.assert_array_equal(a.keyframes[k].T_cw, b.keyframes[k].T_cw)
        np.testing.assert_array_equal(a.keyframes[k].point_ids, b.keyframes[k].point_ids)
