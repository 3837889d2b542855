"""A restarted mapper gets its run's map back from the tracker (an InitialMap of the replica, as
services/tracker.py sends on map_missing) and maps on: reproduced in-process on KITTI frames in
sync mode (repeatable), the mapper replaced mid-run by a fresh one fed the tracker's replica.

The bug (issue 15): the fresh mapper's point ids restarted at MAPPER << 40 | 0 although the resent
map held points the first mapper had made, so new points took existing ids and every later
keyframe failed in local BA with KeyError(1099511627777)."""

from __future__ import annotations

import pytest

from hetslam.io import load_settings, open_dataset
from hetslam.map.ids import MAPPER, PRODUCER_BITS
from hetslam.map.messages import InitialMap
from hetslam.system.components import SlamOptions
from hetslam.system.run import resolve_settings
from hetslam.system.slam import SlamSystem

pytestmark = pytest.mark.slow
RESTART_AT, FRAMES = 14, 30


def test_a_restarted_mapper_continues_the_resent_map_without_id_clashes(kitti07):
    ds = open_dataset(kitti07)
    cfg = load_settings(resolve_settings(kitti07, "KITTI04-12")).with_image_size(*ds.image_size)
    system = SlamSystem(cfg, mode="sync", options=SlamOptions(loop_closing=False, relocalization=False))
    resent = None
    for frame, _ in zip(ds, range(FRAMES)):
        if frame.index == RESTART_AT:
            t = system.tracker
            t._apply_updates()  # as RunTracker._resend_whole_map
            m = t.map
            resent = InitialMap(system.run, [m.keyframe_state(k) for k in sorted(m.keyframes)],
                                [m.point_state(p) for p in sorted(m.points)])  # fmt: skip
            system.mapper = system.components.local_mapper(cfg, system.to_tracker.send, run=system.run, pyramid=t.pyramid)
            system.mapper.receive(resent)
        system.process(frame.index, frame.timestamp, frame.image)  # raised KeyError before the fix
    system.finish()
    made_before = {p.id for p in resent.points if p.id >> PRODUCER_BITS == MAPPER}
    assert made_before, "the resent map must hold points of the first mapper for this test to mean anything"
    mapper = system.mapper
    assert len(mapper.timings) >= 3, "the restarted mapper processed keyframes"
    new_ids = {p for p in mapper.map.points if p >> PRODUCER_BITS == MAPPER} - made_before
    assert new_ids and min(new_ids) > max(made_before)
    for kf in mapper.map.keyframes.values():  # every observation names a point of the map
        assert set(kf.tracked_points().tolist()) <= set(mapper.map.points), kf.id
    assert sum(r.state == "OK" for r in system.records[RESTART_AT:]) >= 0.9 * (FRAMES - RESTART_AT)
