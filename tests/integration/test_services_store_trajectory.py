"""The store's per-frame trajectory follows the mapper's keyframe corrections (ref_kf + T_cr composed
with the keyframe's latest pose, culled keyframes through their parents), and a version-1 store
file is migrated by its writer."""

from __future__ import annotations

import sqlite3

import numpy as np
import pytest

from hetslam.geometry import make_pose, so3_exp
from hetslam.store import KeyframeRecord, LoopRecord, PoseRecord, SqliteStore, StoreError
from hetslam.store.pose_composition import keyframe_pose, place_frames


def _pose(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return make_pose(so3_exp(rng.normal(0, 0.3, 3)), rng.normal(0, 2, 3))


def _inv(T):
    return np.linalg.inv(T)


def test_frames_follow_their_keyframes_through_ba_and_culling(tmp_path):
    run = "r"
    T_k1, T_k2 = _pose(1), _pose(2)  # keyframe poses T_cw as the tracker knew them
    T_c1, T_c2 = _pose(3), _pose(4)  # two frames' poses relative to keyframes 1 and 2 (T_cr)
    with SqliteStore(tmp_path / "s.db") as s:
        s.put_keyframes(run, [KeyframeRecord(1, 0, 0.0, _inv(T_k1)), KeyframeRecord(2, 5, 0.5, _inv(T_k2))])
        s.put_poses(run, [
            PoseRecord(3, 0.3, _inv(T_c1 @ T_k1), "OK", ref_kf=1, T_cr=T_c1),
            PoseRecord(7, 0.7, _inv(T_c2 @ T_k2), "OK", ref_kf=2, T_cr=T_c2),
            PoseRecord(8, 0.8, None, "LOST", "too few matches"),
            PoseRecord(9, 0.9, _pose(9), "OK"),  # a producer without keyframes: kept as published
        ])  # fmt: skip
        # local BA moves keyframe 1; keyframe 2 is culled, its pose kept relative to its parent 1
        T_k1_new = _pose(11)
        T_2p = T_k2 @ _inv(T_k1)
        assert s.apply_map_update(run, 1, [KeyframeRecord(1, 0, 0.0, _inv(T_k1_new))], removed_keyframes=[2],
                                  culled={2: (1, T_2p)})  # fmt: skip
        placed = {r.frame_index: r for r in s.trajectory(run, posed_only=False)}
        raw = {r.frame_index: r for r in s.poses(run, posed_only=False)}
        np.testing.assert_allclose(placed[3].T_wc, _inv(T_c1 @ T_k1_new), atol=1e-12)
        np.testing.assert_allclose(placed[7].T_wc, _inv(T_c2 @ T_2p @ T_k1_new), atol=1e-12)
        np.testing.assert_allclose(placed[9].T_wc, raw[9].T_wc)
        assert placed[8].T_wc is None and placed[8].reason == "too few matches"
        np.testing.assert_allclose(raw[3].T_wc, _inv(T_c1 @ T_k1))  # the tracker's own pose stays
        assert [r.frame_index for r in s.trajectory(run, limit=2, offset=1)] == [7, 9]
        # a reset drops the map: frames placed on it have no place any more (as in-process)
        s.reset_map(run)
        assert [r.frame_index for r in s.trajectory(run)] == [9]


def test_keyframe_pose_chain_and_cycles():
    T1 = _pose(1)
    rel = _pose(2)
    assert keyframe_pose(5, {1: T1}, {}) is None
    np.testing.assert_allclose(keyframe_pose(2, {1: T1}, {2: (1, rel), 3: (2, rel)}), rel @ T1)
    np.testing.assert_allclose(keyframe_pose(3, {1: T1}, {2: (1, rel), 3: (2, rel)}), rel @ rel @ T1)
    assert keyframe_pose(2, {}, {2: (3, rel), 3: (2, rel)}) is None  # a cycle has no pose
    (rec,) = place_frames([PoseRecord(0, 0.0, None, "OK", ref_kf=4, T_cr=np.eye(4))], {1: T1}, {})
    assert rec.T_wc is None


def test_bad_relative_pose_is_refused(tmp_path):
    with SqliteStore(tmp_path / "s.db") as s:
        with pytest.raises(StoreError, match="T_cr of frame 0"):
            s.put_pose("r", PoseRecord(0, 0.0, np.eye(4), "OK", ref_kf=1, T_cr=np.full((4, 4), np.nan)))
        with pytest.raises(StoreError, match="T_cp of culled keyframe 2"):
            s.apply_map_update("r", 1, culled={2: (1, np.zeros((3, 3)))})


def _legacy_store(path, schema_sql: str):
    """A store file as an older hetslam wrote it (schema_sql: its tables and rows)."""
    conn = sqlite3.connect(path)
    conn.executescript(schema_sql)
    conn.commit()
    conn.close()
    return path


def test_a_version_1_store_is_migrated_by_its_writer(tmp_path):
    path = _legacy_store(tmp_path / "v1.db", """
        CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
        INSERT INTO meta VALUES ('schema_version', '1');
        CREATE TABLE runs (run TEXT PRIMARY KEY, created_at REAL NOT NULL, updated_at REAL NOT NULL, map_seq INTEGER NOT NULL DEFAULT 0);
        CREATE TABLE poses (run TEXT NOT NULL, frame_index INTEGER NOT NULL, timestamp REAL NOT NULL, T_wc BLOB,
            state TEXT NOT NULL, reason TEXT NOT NULL, keyframe_id INTEGER NOT NULL, PRIMARY KEY (run, frame_index)) WITHOUT ROWID;
        CREATE TABLE status (run TEXT PRIMARY KEY, state TEXT NOT NULL, reason TEXT NOT NULL, frames_seen INTEGER NOT NULL,
            frames_lost INTEGER NOT NULL, keyframes INTEGER NOT NULL, map_points INTEGER NOT NULL,
            last_frame_index INTEGER NOT NULL, timestamp REAL NOT NULL, updated_at REAL NOT NULL);
        INSERT INTO runs VALUES ('old', 0, 0, 0);
        INSERT INTO poses VALUES ('old', 0, 0.0, NULL, 'LOST', 'why', -1);
    """)
    with pytest.raises(StoreError, match="schema version 1"):
        SqliteStore(path, readonly=True)
    with SqliteStore(path) as s:
        (rec,) = s.poses("old", posed_only=False)
        assert (rec.state, rec.reason, rec.ref_kf, rec.T_cr) == ("LOST", "why", -1, None)
        s.put_pose("old", PoseRecord(1, 0.1, np.eye(4), "OK", ref_kf=0, T_cr=np.eye(4)))
    with SqliteStore(path, readonly=True) as r:
        assert [p.frame_index for p in r.poses("old")] == [1]


def test_closed_loops_are_stored_per_run_and_leave_with_a_reset_map(tmp_path):
    # a version-2 store made before the loops table existed: a reader sees no loops, a writer adds it
    path = _legacy_store(tmp_path / "loops.db", """
        CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
        INSERT INTO meta VALUES ('schema_version', '2');
    """)
    with SqliteStore(path, readonly=True) as r:
        assert r.loops("a") == []
    loop = LoopRecord(40, 3, 290, 12, 85, 1.02, {"fused": 30, "timings_ms": {"compute_sim3": 41.0}})
    with SqliteStore(path) as s:
        s.put_loop("a", loop)
        s.put_loop("a", LoopRecord(20, 2, 150, 9, 60, 0.98))
        s.put_loop("b", LoopRecord(7, 1, 70, 5, 50, 1.0))
        with pytest.raises(StoreError, match="keyframe 9: Sim.3. scale nan"):
            s.put_loop("a", LoopRecord(9, 1, 1, 1, 50, float("nan")))
        with pytest.raises(StoreError, match="keyframe 8: detail is not JSON"):
            s.put_loop("a", LoopRecord(8, 1, 1, 1, 50, 1.0, {"x": object()}))
    with SqliteStore(path, readonly=True) as r:
        got = r.loops("a")
        assert [(g.kf_id, g.frame_index) for g in got] == [(20, 150), (40, 290)]  # in frame order
        assert got[1].detail == loop.detail and got[1].scale == 1.02 and got[1].closed_at > 0
        assert [g.kf_id for g in r.loops("b")] == [7]
    with SqliteStore(path) as s:
        s.reset_map("a")  # a new map: the old loops' keyframes are gone
        assert s.loops("a") == [] and len(s.loops("b")) == 1
