"""The run store on SQLite: per-frame poses, keyframes, map points, status and closed loops of every run.

Durability: WAL journal, each write one transaction, synchronous=NORMAL — a committed write
survives a crash or kill of the writing process (a power cut may lose the last commits). One
writer process (the mapper) and any number of reader processes (the REST API) share the file;
WAL lets readers run while the writer writes. A connection is opened per thread, as sqlite3
connections must not cross threads.
"""

from __future__ import annotations

import json
import os
import sqlite3
import threading
import time
from pathlib import Path

import numpy as np

from hetslam.store.records import (
    KeyframeRecord,
    LoopRecord,
    PoseRecord,
    RunStatus,
    RunSummary,
    StoreError,
    check_pose,
    check_state,
)

SCHEMA_VERSION = 2  # 2: poses.ref_kf/T_cr, status.frames_dropped/keyframes_pending, culled_keyframes

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS runs (
    run TEXT PRIMARY KEY, created_at REAL NOT NULL, updated_at REAL NOT NULL, map_seq INTEGER NOT NULL DEFAULT 0);
CREATE TABLE IF NOT EXISTS poses (
    run TEXT NOT NULL, frame_index INTEGER NOT NULL, timestamp REAL NOT NULL, T_wc BLOB,
    state TEXT NOT NULL, reason TEXT NOT NULL, keyframe_id INTEGER NOT NULL,
    ref_kf INTEGER NOT NULL DEFAULT -1, T_cr BLOB,
    PRIMARY KEY (run, frame_index)) WITHOUT ROWID;
CREATE INDEX IF NOT EXISTS poses_by_time ON poses (run, timestamp);
CREATE TABLE IF NOT EXISTS keyframes (
    run TEXT NOT NULL, kf_id INTEGER NOT NULL, frame_index INTEGER NOT NULL, timestamp REAL NOT NULL,
    T_wc BLOB NOT NULL, PRIMARY KEY (run, kf_id)) WITHOUT ROWID;
CREATE TABLE IF NOT EXISTS map_points (
    run TEXT NOT NULL, point_id INTEGER NOT NULL, x REAL NOT NULL, y REAL NOT NULL, z REAL NOT NULL,
    PRIMARY KEY (run, point_id)) WITHOUT ROWID;
CREATE TABLE IF NOT EXISTS status (
    run TEXT PRIMARY KEY, state TEXT NOT NULL, reason TEXT NOT NULL, frames_seen INTEGER NOT NULL,
    frames_lost INTEGER NOT NULL, keyframes INTEGER NOT NULL, map_points INTEGER NOT NULL,
    last_frame_index INTEGER NOT NULL, timestamp REAL NOT NULL, updated_at REAL NOT NULL,
    frames_dropped INTEGER NOT NULL DEFAULT 0, keyframes_pending INTEGER NOT NULL DEFAULT 0);
CREATE TABLE IF NOT EXISTS culled_keyframes (
    run TEXT NOT NULL, kf_id INTEGER NOT NULL, parent INTEGER NOT NULL, T_cp BLOB NOT NULL,
    PRIMARY KEY (run, kf_id)) WITHOUT ROWID;
CREATE TABLE IF NOT EXISTS loops (
    run TEXT NOT NULL, kf_id INTEGER NOT NULL, loop_kf INTEGER NOT NULL, frame_index INTEGER NOT NULL,
    loop_frame_index INTEGER NOT NULL, matches INTEGER NOT NULL, scale REAL NOT NULL, detail TEXT NOT NULL,
    closed_at REAL NOT NULL, PRIMARY KEY (run, kf_id)) WITHOUT ROWID;
"""
# The loops table is a compatible addition within version 2: every writer creates it when it opens a
# store (IF NOT EXISTS), older readers never look at it, and a reader of a store written before it
# existed sees no loops.
# What a version-1 store lacks; a writer adds it (new columns have defaults, so old rows stay valid).
_MIGRATE_1_TO_2 = (
    "ALTER TABLE poses ADD COLUMN ref_kf INTEGER NOT NULL DEFAULT -1",
    "ALTER TABLE poses ADD COLUMN T_cr BLOB",
    "ALTER TABLE status ADD COLUMN frames_dropped INTEGER NOT NULL DEFAULT 0",
    "ALTER TABLE status ADD COLUMN keyframes_pending INTEGER NOT NULL DEFAULT 0",
)
_POSE_COLUMNS = "run, frame_index, timestamp, T_wc, state, reason, keyframe_id, ref_kf, T_cr"
_STATUS_COLUMNS = ("run, state, reason, frames_seen, frames_lost, keyframes, map_points, last_frame_index, timestamp, "
                   "updated_at, frames_dropped, keyframes_pending")


def _pose_blob(T: np.ndarray | None) -> bytes | None:
    return None if T is None else np.ascontiguousarray(T, dtype="<f8").tobytes()


def _pose_from_blob(b: bytes | None) -> np.ndarray | None:
    return None if b is None else np.frombuffer(b, dtype="<f8").reshape(4, 4).copy()


def _invert(T: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


class SqliteStore:
    """Open (creating unless readonly) the store at `path`."""

    def __init__(self, path: str | os.PathLike, readonly: bool = False, busy_timeout_s: float = 5.0):
        self.path = Path(path)
        self.readonly = readonly
        self._busy_ms = int(busy_timeout_s * 1000)
        self._local = threading.local()
        self._all: list[sqlite3.Connection] = []
        self._lock = threading.Lock()
        if readonly:
            if not self.path.exists():
                raise StoreError(f"store {self.path} does not exist (a reader cannot create it)")
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        conn = self._conn()
        if not readonly:
            with conn:
                conn.executescript(_SCHEMA)
                conn.execute("INSERT OR IGNORE INTO meta VALUES ('schema_version', ?)", (str(SCHEMA_VERSION),))
                if self._schema_version(conn) == 1:
                    for stmt in _MIGRATE_1_TO_2:
                        conn.execute(stmt)
                    conn.execute("UPDATE meta SET value = ? WHERE key = 'schema_version'", (str(SCHEMA_VERSION),))
        found = self._schema_version(conn)
        if found != SCHEMA_VERSION:
            raise StoreError(f"store {self.path} has schema version {found}, this build reads {SCHEMA_VERSION}")

    # -- connections --------------------------------------------------------------------------
    def _conn(self) -> sqlite3.Connection:
        conn = getattr(self._local, "conn", None)
        if conn is None:
            try:
                if self.readonly:
                    conn = sqlite3.connect(f"file:{self.path}?mode=ro", uri=True, timeout=self._busy_ms / 1000, check_same_thread=False)
                else:
                    conn = sqlite3.connect(self.path, timeout=self._busy_ms / 1000, check_same_thread=False)
                    conn.execute("PRAGMA journal_mode=WAL")
                    conn.execute("PRAGMA synchronous=NORMAL")
                conn.execute(f"PRAGMA busy_timeout={self._busy_ms}")
            except sqlite3.Error as exc:
                raise StoreError(f"cannot open store {self.path}: {exc}") from None
            self._local.conn = conn
            with self._lock:
                self._all.append(conn)
        return conn

    @staticmethod
    def _schema_version(conn: sqlite3.Connection) -> int | None:
        try:
            row = conn.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()
        except sqlite3.Error as exc:
            raise StoreError(f"store is not a hetslam store ({exc})") from None
        return int(row[0]) if row else None

    def close(self) -> None:
        with self._lock:
            for conn in self._all:
                conn.close()
            self._all.clear()
        self._local = threading.local()

    def __enter__(self) -> "SqliteStore":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _write(self):
        if self.readonly:
            raise StoreError(f"store {self.path} is open read-only")
        return self._conn()

    @staticmethod
    def _touch(conn: sqlite3.Connection, run: str, now: float) -> None:
        if not isinstance(run, str) or not run:
            raise StoreError(f"run name {run!r} must be a non-empty string")
        conn.execute(
            "INSERT INTO runs (run, created_at, updated_at) VALUES (?, ?, ?) "
            "ON CONFLICT(run) DO UPDATE SET updated_at = excluded.updated_at",
            (run, now, now),
        )

    # -- writes (one writer process) ----------------------------------------------------------
    def put_poses(self, run: str, poses: list[PoseRecord]) -> None:
        """Insert or replace per-frame records (a later record for the same frame wins)."""
        rows = []
        for p in poses:
            check_state(p.state)
            T = None if p.T_wc is None else check_pose(p.T_wc, f"pose of frame {p.frame_index}")
            T_cr = None if p.T_cr is None else check_pose(p.T_cr, f"T_cr of frame {p.frame_index}")
            ref_kf = int(p.ref_kf) if T_cr is not None else -1
            rows.append((run, int(p.frame_index), float(p.timestamp), _pose_blob(T), p.state, p.reason, int(p.keyframe_id),
                         ref_kf, _pose_blob(T_cr)))  # fmt: skip
        conn = self._write()
        with conn:
            self._touch(conn, run, time.time())
            conn.executemany(f"INSERT OR REPLACE INTO poses ({_POSE_COLUMNS}) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)", rows)

    def put_pose(self, run: str, pose: PoseRecord) -> None:
        self.put_poses(run, [pose])

    def put_keyframes(self, run: str, keyframes: list[KeyframeRecord]) -> None:
        rows = [
            (run, int(k.kf_id), int(k.frame_index), float(k.timestamp), _pose_blob(check_pose(k.T_wc, f"keyframe {k.kf_id}")))
            for k in keyframes
        ]
        conn = self._write()
        with conn:
            self._touch(conn, run, time.time())
            conn.executemany("INSERT OR REPLACE INTO keyframes VALUES (?, ?, ?, ?, ?)", rows)

    def put_map_points(self, run: str, ids, xyz) -> None:
        ids = np.asarray(ids, dtype=np.int64).reshape(-1)
        xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
        if len(ids) != len(xyz):
            raise StoreError(f"{len(ids)} point ids for {len(xyz)} positions")
        if not np.isfinite(xyz).all():
            raise StoreError("map point positions contain NaN or Inf")
        conn = self._write()
        with conn:
            self._touch(conn, run, time.time())
            conn.executemany(
                "INSERT OR REPLACE INTO map_points VALUES (?, ?, ?, ?, ?)",
                [(run, int(i), float(p[0]), float(p[1]), float(p[2])) for i, p in zip(ids, xyz)],
            )

    def apply_map_update(
        self,
        run: str,
        seq: int,
        keyframes: list[KeyframeRecord] = (),
        point_ids=(),
        point_xyz=(),
        removed_points=(),
        removed_keyframes=(),
        culled: dict | None = None,
    ) -> bool:
        """Apply one sequence-numbered map update in one transaction. -> False (and nothing done)
        when seq is not newer than the last applied one (a duplicate after a restart or resend).

        culled {kf_id: (parent, T_cp)}: removed keyframes' poses relative to their parents, so frames
        that used them as reference keep a place (see trajectory())."""
        point_ids = np.asarray(point_ids, dtype=np.int64).reshape(-1)
        point_xyz = np.asarray(point_xyz, dtype=np.float64).reshape(-1, 3)
        if len(point_ids) != len(point_xyz):
            raise StoreError(f"map update {seq}: {len(point_ids)} point ids for {len(point_xyz)} positions")
        if not np.isfinite(point_xyz).all():
            raise StoreError(f"map update {seq}: point positions contain NaN or Inf")
        kf_rows = [
            (run, int(k.kf_id), int(k.frame_index), float(k.timestamp), _pose_blob(check_pose(k.T_wc, f"keyframe {k.kf_id}")))
            for k in keyframes
        ]
        conn = self._write()
        with conn:
            self._touch(conn, run, time.time())
            (last,) = conn.execute("SELECT map_seq FROM runs WHERE run = ?", (run,)).fetchone()
            if int(seq) <= last:
                return False
            conn.executemany("INSERT OR REPLACE INTO keyframes VALUES (?, ?, ?, ?, ?)", kf_rows)
            conn.executemany(
                "INSERT OR REPLACE INTO map_points VALUES (?, ?, ?, ?, ?)",
                [(run, int(i), float(p[0]), float(p[1]), float(p[2])) for i, p in zip(point_ids, point_xyz)],
            )
            conn.executemany("DELETE FROM map_points WHERE run = ? AND point_id = ?", [(run, int(i)) for i in removed_points])
            conn.executemany("DELETE FROM keyframes WHERE run = ? AND kf_id = ?", [(run, int(i)) for i in removed_keyframes])
            conn.executemany(
                "INSERT OR REPLACE INTO culled_keyframes VALUES (?, ?, ?, ?)",
                [(run, int(k), int(par), _pose_blob(check_pose(T, f"T_cp of culled keyframe {k}"))) for k, (par, T) in (culled or {}).items()],
            )
            conn.execute("UPDATE runs SET map_seq = ? WHERE run = ?", (int(seq), run))
        return True

    def reset_map(self, run: str) -> None:
        """Drop a run's keyframes and map points (the tracker restarted its map); poses stay."""
        conn = self._write()
        with conn:
            self._touch(conn, run, time.time())
            conn.execute("DELETE FROM keyframes WHERE run = ?", (run,))
            conn.execute("DELETE FROM map_points WHERE run = ?", (run,))
            conn.execute("DELETE FROM culled_keyframes WHERE run = ?", (run,))
            conn.execute("DELETE FROM loops WHERE run = ?", (run,))  # their keyframes are gone

    def put_loop(self, run: str, loop: LoopRecord) -> None:
        """Record a closed loop (one per closing keyframe; a repeat replaces it)."""
        if not np.isfinite(loop.scale) or loop.scale <= 0:
            raise StoreError(f"loop at keyframe {loop.kf_id}: Sim(3) scale {loop.scale} is not a positive number")
        try:
            detail = json.dumps(loop.detail)
        except (TypeError, ValueError) as exc:
            raise StoreError(f"loop at keyframe {loop.kf_id}: detail is not JSON ({exc})") from None
        now = time.time()
        conn = self._write()
        with conn:
            self._touch(conn, run, now)
            conn.execute("INSERT OR REPLACE INTO loops VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                         (run, int(loop.kf_id), int(loop.loop_kf), int(loop.frame_index), int(loop.loop_frame_index),
                          int(loop.matches), float(loop.scale), detail, now))  # fmt: skip

    def put_status(self, status: RunStatus) -> None:
        check_state(status.state)
        now = time.time()
        conn = self._write()
        with conn:
            self._touch(conn, status.run, now)
            conn.execute(
                f"INSERT OR REPLACE INTO status ({_STATUS_COLUMNS}) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (status.run, status.state, status.reason, int(status.frames_seen), int(status.frames_lost),
                 int(status.keyframes), int(status.map_points), int(status.last_frame_index),
                 float(status.timestamp), now, int(status.frames_dropped), int(status.keyframes_pending)),
            )  # fmt: skip

    # -- reads (any process) ------------------------------------------------------------------
    def has_run(self, run: str) -> bool:
        return self._conn().execute("SELECT 1 FROM runs WHERE run = ?", (run,)).fetchone() is not None

    def run_version(self, run: str) -> tuple[float, int] | None:
        """(updated_at, map_seq) of a run, None for an unknown run. Every write to a run's records
        moves updated_at, so a reader can key a cache of anything derived from the run on it."""
        row = self._conn().execute("SELECT updated_at, map_seq FROM runs WHERE run = ?", (run,)).fetchone()
        return None if row is None else (float(row[0]), int(row[1]))

    def store_version(self) -> tuple[int, float]:
        """(number of runs, latest updated_at): changes with any write to any run."""
        n, last = self._conn().execute("SELECT COUNT(*), MAX(updated_at) FROM runs").fetchone()
        return int(n), float(last or 0.0)

    def map_seq(self, run: str) -> int:
        row = self._conn().execute("SELECT map_seq FROM runs WHERE run = ?", (run,)).fetchone()
        return int(row[0]) if row else 0

    def list_runs(self) -> list[RunSummary]:
        rows = self._conn().execute(
            """SELECT r.run, r.updated_at,
                 (SELECT COUNT(*) FROM poses p WHERE p.run = r.run),
                 (SELECT COUNT(*) FROM poses p WHERE p.run = r.run AND p.T_wc IS NOT NULL),
                 (SELECT COUNT(*) FROM keyframes k WHERE k.run = r.run),
                 (SELECT COUNT(*) FROM map_points m WHERE m.run = r.run),
                 (SELECT MIN(timestamp) FROM poses p WHERE p.run = r.run),
                 (SELECT MAX(timestamp) FROM poses p WHERE p.run = r.run),
                 (SELECT state FROM status s WHERE s.run = r.run)
               FROM runs r ORDER BY r.run"""
        ).fetchall()
        return [
            RunSummary(run=r[0], updated_at=r[1], frames=r[2], posed_frames=r[3], keyframes=r[4], map_points=r[5],
                       first_timestamp=r[6], last_timestamp=r[7], state=r[8])
            for r in rows
        ]  # fmt: skip

    def poses(
        self,
        run: str,
        t0: float | None = None,
        t1: float | None = None,
        limit: int | None = None,
        offset: int = 0,
        posed_only: bool = True,
    ) -> list[PoseRecord]:
        """Per-frame records ordered by frame index, within [t0, t1] seconds when given."""
        sql = "SELECT frame_index, timestamp, T_wc, state, reason, keyframe_id, ref_kf, T_cr FROM poses WHERE run = ?"
        args: list = [run]
        if posed_only:
            sql += " AND T_wc IS NOT NULL"
        if t0 is not None:
            sql += " AND timestamp >= ?"
            args.append(float(t0))
        if t1 is not None:
            sql += " AND timestamp <= ?"
            args.append(float(t1))
        sql += " ORDER BY frame_index LIMIT ? OFFSET ?"
        args += [-1 if limit is None else int(limit), int(offset)]
        return [
            PoseRecord(frame_index=r[0], timestamp=r[1], T_wc=_pose_from_blob(r[2]), state=r[3], reason=r[4], keyframe_id=r[5],
                       ref_kf=r[6], T_cr=_pose_from_blob(r[7]))
            for r in self._conn().execute(sql, args)
        ]

    def culled_keyframes(self, run: str) -> dict[int, tuple[int, np.ndarray]]:
        """Culled keyframes of a run: {kf_id: (parent, T_cp)}."""
        rows = self._conn().execute("SELECT kf_id, parent, T_cp FROM culled_keyframes WHERE run = ?", (run,))
        return {int(r[0]): (int(r[1]), _pose_from_blob(r[2])) for r in rows}

    def trajectory(
        self,
        run: str,
        t0: float | None = None,
        t1: float | None = None,
        limit: int | None = None,
        offset: int = 0,
        posed_only: bool = True,
    ) -> list[PoseRecord]:
        """Per-frame records with each T_wc placed on its reference keyframe's latest pose (after
        local BA and culling), as the in-process run's trajectory file; poses() gives the tracker's.
        A frame whose keyframe a map reset dropped has no place (T_wc None; left out if posed_only)."""
        from hetslam.store.pose_composition import place_frames

        recs = self.poses(run, t0, t1, posed_only=False)
        kfs = {k.kf_id: _invert(k.T_wc) for k in self.keyframes(run)}
        placed = place_frames(recs, kfs, self.culled_keyframes(run))
        if posed_only:
            placed = [r for r in placed if r.T_wc is not None]
        return placed[offset:] if limit is None else placed[offset : offset + int(limit)]

    def keyframes(
        self, run: str, t0: float | None = None, t1: float | None = None, limit: int | None = None, offset: int = 0
    ) -> list[KeyframeRecord]:
        sql = "SELECT kf_id, frame_index, timestamp, T_wc FROM keyframes WHERE run = ?"
        args: list = [run]
        if t0 is not None:
            sql += " AND timestamp >= ?"
            args.append(float(t0))
        if t1 is not None:
            sql += " AND timestamp <= ?"
            args.append(float(t1))
        sql += " ORDER BY timestamp, kf_id LIMIT ? OFFSET ?"
        args += [-1 if limit is None else int(limit), int(offset)]
        return [
            KeyframeRecord(kf_id=r[0], frame_index=r[1], timestamp=r[2], T_wc=_pose_from_blob(r[3]))
            for r in self._conn().execute(sql, args)
        ]

    def map_points(self, run: str) -> tuple[np.ndarray, np.ndarray]:
        """-> ids (M,) int64, xyz (M,3) float64, ordered by id."""
        rows = self._conn().execute(
            "SELECT point_id, x, y, z FROM map_points WHERE run = ? ORDER BY point_id", (run,)
        ).fetchall()
        if not rows:
            return np.zeros(0, dtype=np.int64), np.zeros((0, 3))
        a = np.array(rows, dtype=np.float64)
        return np.array([r[0] for r in rows], dtype=np.int64), a[:, 1:4]

    def loops(self, run: str) -> list[LoopRecord]:
        """The run's closed loops, in the order of their keyframes' frames."""
        try:
            rows = self._conn().execute(
                "SELECT kf_id, loop_kf, frame_index, loop_frame_index, matches, scale, detail, closed_at FROM loops "
                "WHERE run = ? ORDER BY frame_index", (run,)).fetchall()  # fmt: skip
        except sqlite3.OperationalError as exc:
            if "no such table" in str(exc):  # a store its writer made before loops were recorded
                return []
            raise StoreError(f"store {self.path}: {exc}") from None
        return [LoopRecord(int(k), int(lk), int(f), int(lf), int(m), float(sc), json.loads(d), float(t))
                for k, lk, f, lf, m, sc, d, t in rows]

    def status(self, run: str) -> RunStatus | None:
        r = self._conn().execute(f"SELECT {_STATUS_COLUMNS} FROM status WHERE run = ?", (run,)).fetchone()
        if r is None:
            return None
        return RunStatus(run=r[0], state=r[1], reason=r[2], frames_seen=r[3], frames_lost=r[4], keyframes=r[5],
                         map_points=r[6], last_frame_index=r[7], timestamp=r[8], updated_at=r[9],
                         frames_dropped=r[10], keyframes_pending=r[11])  # fmt: skip
