"""Durable per-run store of trajectories, keyframes, map points and tracker status (SQLite).

    store = SqliteStore("runs.db")                 # the writer (mapper)
    store.put_pose("kitti07", PoseRecord(0, 0.0, T_wc, "OK"))
    reader = SqliteStore("runs.db", readonly=True)  # any other process (REST API)
"""

from hetslam.store.records import (
    TRACKING_STATES,
    KeyframeRecord,
    LoopRecord,
    PoseRecord,
    RunStatus,
    RunSummary,
    StoreError,
)
from hetslam.store.sqlite import SqliteStore

__all__ = [
    "TRACKING_STATES",
    "KeyframeRecord",
    "LoopRecord",
    "PoseRecord",
    "RunStatus",
    "RunSummary",
    "SqliteStore",
    "StoreError",
]
