"""Placing frames on their keyframes' latest poses, the way the in-process run does at its end
(SlamSystem.frame_poses, ORB-SLAM2's SaveTrajectory): T_cw(frame) = T_cr @ T_cw(ref keyframe), where a
culled keyframe's pose follows its parent chain (ORB-SLAM2's mTcp). Pure functions, no SQL."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from hetslam.store.records import PoseRecord

MAX_CHAIN = 10000  # a parent chain longer than this is a cycle (a corrupt store), not a map


def keyframe_pose(kf_id: int, keyframes_T_cw: dict[int, np.ndarray], culled: dict[int, tuple[int, np.ndarray]]) -> np.ndarray | None:
    """T_cw of a keyframe, also of a culled one through culled {kf: (parent, T_cp)}; None if unknown."""
    T = np.eye(4)
    for _ in range(MAX_CHAIN):
        if kf_id in keyframes_T_cw:
            return T @ keyframes_T_cw[kf_id]
        if kf_id not in culled:
            return None
        kf_id, T_cp = culled[kf_id]
        T = T @ T_cp
    return None


def place_frames(records: list[PoseRecord], keyframes_T_cw: dict[int, np.ndarray],
                 culled: dict[int, tuple[int, np.ndarray]]) -> list[PoseRecord]:
    """Each record with its T_wc recomputed from (ref_kf, T_cr) and the keyframe's latest pose.

    A record whose reference keyframe is not in the map (a map reset dropped it) gets T_wc None, as
    the in-process run leaves such frames out of its trajectory (the tracker's own pose stays in the
    raw records). A record without a reference keyframe keeps its T_wc: a producer that knows no
    keyframes (or a version-1 store) wrote it."""
    cache: dict[int, np.ndarray | None] = {}
    out = []
    for r in records:
        if r.T_cr is None or r.ref_kf < 0:
            out.append(r)
            continue
        T_wc = None
        if r.ref_kf not in cache:
            cache[r.ref_kf] = keyframe_pose(r.ref_kf, keyframes_T_cw, culled)
        T_kw = cache[r.ref_kf]
        if T_kw is not None:
            T_wc = np.linalg.inv(r.T_cr @ T_kw)
        out.append(replace(r, T_wc=T_wc))
    return out
