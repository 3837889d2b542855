"""The first two keyframes and their points after a successful initialization (CreateInitialMapMonocular)."""

from __future__ import annotations

import numpy as np

from hetslam.camera import PinholeCamera
from hetslam.map import IdAllocator, KeyFrame, Map, MapPoint
from hetslam.map.bundle import optimize_map
from hetslam.tracking.frame import Frame

INITIAL_BA_ITERATIONS = 20
MIN_TRACKED_AFTER_INIT = 100


class InitialMapError(Exception):
    """The reconstruction did not give a usable map (too few points after BA, bad depth)."""


def keyframe_from_frame(frame: Frame, kf_id: int) -> KeyFrame:
    ids = np.where(frame.outlier, -1, frame.point_ids)
    return KeyFrame(kf_id, frame.index, frame.timestamp, frame.T_cw.copy(), frame.uv, frame.uvu, frame.octave,
                    frame.angle, frame.desc, ids.astype(np.int64))


def build_initial_map(
    the_map: Map,
    ref: Frame,
    cur: Frame,
    matches12: np.ndarray,
    R21: np.ndarray,
    t21: np.ndarray,
    points: np.ndarray,
    triangulated: np.ndarray,
    camera: PinholeCamera,
    kf_ids: IdAllocator,
    point_ids: IdAllocator,
) -> tuple[KeyFrame, KeyFrame]:
    """Fill an empty map with two keyframes, triangulated points, a full BA and the median-depth scale."""
    ref.T_cw = np.eye(4)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R21, np.ravel(t21)
    cur.T_cw = T
    kf0 = keyframe_from_frame(ref, kf_ids.next())
    kf1 = keyframe_from_frame(cur, kf_ids.next())
    kf0.point_ids[:] = -1
    kf1.point_ids[:] = -1
    the_map.add_keyframe(kf0)
    the_map.add_keyframe(kf1)
    the_map.parent[kf0.id], the_map.parent[kf1.id] = -1, kf0.id
    for i1 in np.flatnonzero((matches12 >= 0) & triangulated):
        pid = point_ids.next()
        the_map.add_point(MapPoint(pid, points[i1].astype(np.float64), kf0.desc[i1].copy(), kf1.id, kf1.id))
        the_map.add_observation(pid, kf0.id, int(i1))
        the_map.add_observation(pid, kf1.id, int(matches12[i1]))
    for pid in list(the_map.points):
        the_map.update_descriptor(pid)
        the_map.update_normal_and_depth(pid)

    optimize_map(the_map, camera, fixed={kf0.id}, iterations=INITIAL_BA_ITERATIONS)

    depths = _scene_depths(kf0, the_map)
    if len(depths) == 0 or np.median(depths) <= 0 or len(kf1.tracked_points()) < MIN_TRACKED_AFTER_INIT:
        raise InitialMapError(
            f"initial map too weak after BA ({len(kf1.tracked_points())} points tracked, need {MIN_TRACKED_AFTER_INIT})"
        )
    inv_median = 1.0 / float(np.median(depths))
    T1 = kf1.T_cw.copy()
    T1[:3, 3] *= inv_median
    kf1.T_cw = T1
    for p in the_map.points.values():
        p.pos = p.pos * inv_median
    for pid in list(the_map.points):
        the_map.update_normal_and_depth(pid)
    ref.T_cw, cur.T_cw = kf0.T_cw.copy(), kf1.T_cw.copy()
    return kf0, kf1


def _scene_depths(kf: KeyFrame, the_map: Map) -> np.ndarray:
    ids = kf.tracked_points()
    if len(ids) == 0:
        return np.zeros(0)
    pos = np.array([the_map.points[int(i)].pos for i in ids])
    return pos @ kf.T_cw[2, :3] + kf.T_cw[2, 3]
