"""A columnar copy of map-point state for vectorized gathers (the tracker's local map, every frame).

Map.point_arrays gathers pos, desc, normal and the distance range of thousands of points per frame;
reading them from MapPoint objects costs a Python step per point and field. The table keeps them as
arrays, one row per point, and is brought up to date from the Map's change marks (dirty and removed
points, which every change must set so that replicas hear of it), so a frame pays only for the
points that changed since the last gather.
"""

from __future__ import annotations

from operator import attrgetter

import numpy as np

FIELDS = ("pos", "desc", "normal", "min_dist", "max_dist")
_FIELDS_OF = attrgetter("id", *FIELDS)


class PointTable:
    def __init__(self) -> None:
        self._n = 0  # rows in use (free rows of removed points stay, with id -1)
        self.ids = np.zeros(0, np.int64)
        self.pos = np.zeros((0, 3))
        self.desc = np.zeros((0, 32), np.uint8)
        self.normal = np.zeros((0, 3))
        self.min_dist = np.zeros(0)
        self.max_dist = np.zeros(0)
        self._stale: set[int] = set()
        self._sorted: tuple[np.ndarray, np.ndarray] | None = None  # (ids ascending, their rows)

    def mark_stale(self, ids) -> None:
        """These points changed or went: re-read (or drop) them before the next lookup."""
        self._stale.update(ids)

    def rows(self, ids: np.ndarray, points: dict) -> np.ndarray:
        """Row of every id (all must be in `points`, the map's id -> MapPoint), reading changed and
        unseen points from their objects first."""
        ids = np.asarray(ids, np.int64).reshape(-1)
        if self._stale:
            stale, self._stale = self._stale, set()
            live = [points[i] for i in stale if i in points]
            if len(live) < len(stale):
                self._drop(np.fromiter((i for i in stale if i not in points), np.int64))
            self._write(live)
        rows = self._lookup(ids)
        miss = rows < 0
        if miss.any():
            self._write([points[int(i)] for i in np.unique(ids[miss])])  # KeyError for an unknown id, as before
            rows = self._lookup(ids)
        return rows

    def _index(self) -> tuple[np.ndarray, np.ndarray]:
        """(live ids ascending, their rows): built by one sort, then kept sorted by inserting the new
        ids and deleting the dropped ones (every replica update adds and drops points: a re-sort of the
        whole table after each cost more than the update's own rows)."""
        if self._sorted is None:
            live = np.flatnonzero(self.ids[: self._n] >= 0)
            order = np.argsort(self.ids[live], kind="stable")
            self._sorted = (self.ids[live][order], live[order])
        return self._sorted

    def _lookup(self, ids: np.ndarray) -> np.ndarray:
        sid, srow = self._index()
        if len(sid) == 0:
            return np.full(len(ids), -1, np.int64)
        at = np.minimum(np.searchsorted(sid, ids), len(sid) - 1)
        return np.where(sid[at] == ids, srow[at], -1)

    def _drop(self, ids: np.ndarray) -> None:
        sid, srow = self._index()
        if len(sid) == 0 or len(ids) == 0:
            return
        at = np.minimum(np.searchsorted(sid, ids), len(sid) - 1)
        at = at[sid[at] == ids]
        if len(at):
            self.ids[srow[at]] = -1
            keep = np.ones(len(sid), bool)
            keep[at] = False
            self._sorted = (sid[keep], srow[keep])

    def write(self, pts: list) -> None:
        """Set the rows of these points (objects with id and the FIELDS: MapPoints or PointStates),
        adding rows for new ids."""
        self._write(pts)

    def _write(self, pts: list) -> None:
        if not pts:
            return
        # one attribute fetch per point, then one array per field
        ids, pos, desc, normal, min_dist, max_dist = zip(*map(_FIELDS_OF, pts))
        ids = np.array(ids, np.int64)
        rows = self._lookup(ids)
        new = np.flatnonzero(rows < 0)
        if len(new):
            rows[new] = self._n + np.arange(len(new))
            self._n += len(new)
            if self._n > len(self.ids):
                self._grow(max(self._n, 2 * len(self.ids), 1024))
            # into the sorted index where they belong (lower row first among equal ids, as the sort)
            order = np.argsort(ids[new], kind="stable")
            nid, nrow = ids[new][order], rows[new][order]
            sid, srow = self._sorted
            at = np.searchsorted(sid, nid)
            self._sorted = (np.insert(sid, at, nid), np.insert(srow, at, nrow))
        self.ids[rows] = ids
        self.pos[rows] = np.concatenate(pos).reshape(-1, 3)
        self.desc[rows] = np.concatenate(desc).reshape(-1, 32)
        self.normal[rows] = np.concatenate(normal).reshape(-1, 3)
        self.min_dist[rows] = min_dist
        self.max_dist[rows] = max_dist

    def _grow(self, cap: int) -> None:
        def grown(a, fill=0):
            out = np.full((cap,) + a.shape[1:], fill, a.dtype)
            out[: len(a)] = a
            return out

        self.ids = grown(self.ids, -1)
        for f in FIELDS:
            setattr(self, f, grown(getattr(self, f)))
