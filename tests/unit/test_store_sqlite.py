"""The SQLite run store: durable across reopen, queries by time/page, map updates in order."""

import multiprocessing as mp

import numpy as np
import pytest

from hetslam.store import KeyframeRecord, PoseRecord, RunStatus, SqliteStore, StoreError


def _T(x: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = [x, 0.0, 2.0 * x]
    return T


def _fill(store: SqliteStore, run: str = "r", n: int = 10) -> None:
    poses = [PoseRecord(i, 0.25 * i, _T(i) if i != 3 else None, "OK" if i != 3 else "LOST", "" if i != 3 else "too few matches")
             for i in range(n)]  # fmt: skip
    store.put_poses(run, poses)
    store.put_keyframes(run, [KeyframeRecord(0, 0, 0.0, _T(0)), KeyframeRecord(1, 5, 1.25, _T(5))])
    store.put_map_points(run, [10, 11], [[1, 2, 3], [4, 5, 6]])
    store.put_status(RunStatus(run, "OK", "", frames_seen=n, frames_lost=1, keyframes=2, map_points=2, last_frame_index=n - 1))


def test_survives_reopen(tmp_path):
    path = tmp_path / "runs.db"
    with SqliteStore(path) as s:
        _fill(s)
    with SqliteStore(path) as s:
        poses = s.poses("r", posed_only=False)
        assert [p.frame_index for p in poses] == list(range(10))
        assert poses[3].T_wc is None and poses[3].reason == "too few matches"
        assert np.array_equal(poses[4].T_wc, _T(4))
        assert [k.kf_id for k in s.keyframes("r")] == [0, 1]
        ids, xyz = s.map_points("r")
        assert ids.tolist() == [10, 11] and xyz.tolist() == [[1, 2, 3], [4, 5, 6]]
        assert s.status("r").frames_lost == 1
        (summary,) = s.list_runs()
        assert (summary.run, summary.frames, summary.posed_frames, summary.keyframes, summary.map_points) == ("r", 10, 9, 2, 2)


def _write_then_die(path: str) -> None:
    store = SqliteStore(path)
    _fill(store, "killed", 4)
    import os

    os._exit(0)  # no close, no cleanup: committed writes must still be there


def test_committed_writes_survive_an_abrupt_exit(tmp_path):
    path = tmp_path / "runs.db"
    proc = mp.get_context("spawn").Process(target=_write_then_die, args=(str(path),))
    proc.start()
    proc.join(30)
    assert proc.exitcode == 0
    with SqliteStore(path, readonly=True) as s:
        assert len(s.poses("killed", posed_only=False)) == 4


def test_time_window_and_paging(tmp_path):
    with SqliteStore(tmp_path / "s.db") as s:
        _fill(s)
        assert [p.frame_index for p in s.poses("r", t0=0.5, t1=1.5)] == [2, 4, 5, 6]
        assert [p.frame_index for p in s.poses("r", limit=3, offset=2)] == [2, 4, 5]
        assert [k.kf_id for k in s.keyframes("r", t0=0.25)] == [1]
        assert s.poses("unknown") == [] and s.status("unknown") is None and not s.has_run("unknown")


def test_later_record_for_a_frame_wins(tmp_path):
    with SqliteStore(tmp_path / "s.db") as s:
        s.put_pose("r", PoseRecord(0, 0.0, None, "INITIALIZING", "waiting for parallax"))
        s.put_pose("r", PoseRecord(0, 0.0, _T(1), "OK"))
        (p,) = s.poses("r")
        assert p.state == "OK" and np.array_equal(p.T_wc, _T(1))


def test_map_updates_apply_in_sequence_and_duplicates_are_ignored(tmp_path):
    with SqliteStore(tmp_path / "s.db") as s:
        assert s.apply_map_update("r", 1, [KeyframeRecord(0, 0, 0.0, _T(0))], [1, 2, 3], np.ones((3, 3)))
        assert s.apply_map_update("r", 2, [KeyframeRecord(0, 0, 0.0, _T(9))], [2], [[7, 7, 7]], removed_points=[3])
        assert not s.apply_map_update("r", 2, [], [99], [[0, 0, 0]])  # resent: ignored
        ids, xyz = s.map_points("r")
        assert ids.tolist() == [1, 2] and xyz[1].tolist() == [7, 7, 7]
        assert np.array_equal(s.keyframes("r")[0].T_wc, _T(9))
        assert s.map_seq("r") == 2


def test_reader_sees_writer_and_cannot_write(tmp_path):
    path = tmp_path / "s.db"
    writer = SqliteStore(path)
    reader = SqliteStore(path, readonly=True)
    writer.put_pose("r", PoseRecord(0, 0.0, _T(0), "OK"))
    assert len(reader.poses("r")) == 1
    writer.put_pose("r", PoseRecord(1, 0.1, _T(1), "OK"))
    assert len(reader.poses("r")) == 2
    with pytest.raises(StoreError, match="read-only"):
        reader.put_pose("r", PoseRecord(2, 0.2, _T(2), "OK"))
    writer.close()
    reader.close()


def test_bad_records_are_named(tmp_path):
    with SqliteStore(tmp_path / "s.db") as s:
        with pytest.raises(StoreError, match="tracking state 'FINE'"):
            s.put_pose("r", PoseRecord(0, 0.0, _T(0), "FINE"))
        with pytest.raises(StoreError, match=r"pose of frame 0: expected a finite \(4,4\)"):
            s.put_pose("r", PoseRecord(0, 0.0, np.eye(3), "OK"))
        with pytest.raises(StoreError, match="2 point ids for 1 positions"):
            s.put_map_points("r", [1, 2], [[0, 0, 0]])
        with pytest.raises(StoreError, match="run name"):
            s.put_pose("", PoseRecord(0, 0.0, _T(0), "OK"))
    with pytest.raises(StoreError, match="does not exist"):
        SqliteStore(tmp_path / "missing.db", readonly=True)


def test_foreign_file_is_refused(tmp_path):
    path = tmp_path / "other.db"
    import sqlite3

    sqlite3.connect(path).execute("CREATE TABLE x (a)").connection.commit()
    with pytest.raises(StoreError, match="not a hetslam store"):
        SqliteStore(path, readonly=True)
