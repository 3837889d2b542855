"""A stored run (the services' SQLite store, hetslam.store) replayed into a rerun recording.

The store keeps each frame's pose record (the tracker's pose, state and reason), the keyframes on
their latest poses, the final map points and the closed loops; not the images, keypoints or the
keyframes' associations. So a replay shows the tracked trajectory frame by frame, each keyframe
from the frame it was made at (on its final pose), the loops at the frames they closed, and the
map points and the trajectory placed on the final keyframes (as trajectory.tum) at the last frame;
no image, keypoint colours, covisibility or observation counts (every point is drawn as seen once)."""

from __future__ import annotations

import numpy as np

from hetslam.store import SqliteStore
from hetslam.store.records import StoreError
from hetslam.viewer.model import stored_loop
from hetslam.viewer.rerun_log import RerunSink, set_frame_time


def replay_store(store: SqliteStore, run: str, sink: RerunSink) -> dict[str, int]:
    """Log run `run` of `store` through sink; returns what was logged (frames, keyframes, points, loops)."""
    if not store.has_run(run):
        known = ", ".join(r.run for r in store.list_runs()) or "none"
        raise StoreError(f"store {store.path}: no run {run!r} (runs there: {known})")
    poses = store.poses(run, posed_only=False)
    kfs = sorted(store.keyframes(run), key=lambda k: k.frame_index)
    loops = store.loops(run)
    ids, xyz = store.map_points(run)
    sink.start(run, None)
    kf_at = {}
    for k in kfs:
        kf_at.setdefault(k.frame_index, []).append(k)
    loops_at = {}
    for lp in loops:
        loops_at.setdefault(lp.frame_index, []).append(lp)
    for rec in poses:
        for k in kf_at.pop(rec.frame_index, []):
            sink.model.put_keyframe_pose(k.kf_id, k.frame_index, k.timestamp, np.linalg.inv(k.T_wc))
            sink._map_dirty = True
        for lp in loops_at.pop(rec.frame_index, []):
            sink._frame_time = (rec.frame_index, rec.timestamp)
            sink.map_message(stored_loop(lp))
        sink.pose(rec.frame_index, rec.timestamp, rec.state, rec.reason, rec.T_wc, rec.keyframe_id)
    for rest in kf_at.values():  # keyframes of frames without a pose record
        for k in rest:
            sink.model.put_keyframe_pose(k.kf_id, k.frame_index, k.timestamp, np.linalg.inv(k.T_wc))
    sink.model.points = {int(i): p for i, p in zip(ids, xyz)}
    sink._map_dirty = True
    sink.log_map(force=True)
    placed = [r.T_wc[:3, 3] for r in store.trajectory(run)]
    if placed and poses:
        set_frame_time(sink.rec, poses[-1].frame_index, poses[-1].timestamp)
        sink.rec.log("world/trajectory_final", sink.rr.LineStrips3D([np.array(placed)], colors=[[0, 200, 255]],
                                                                    radii=[-1.5]))
    return {"frames": len(poses), "keyframes": len(kfs), "map_points": len(ids), "loops": len(loops)}
