"""Sets of point ids as sorted int64 arrays: np.unique / np.isin results by one sort and a mask.

numpy 2.4's np.unique costs about 8x a plain sort plus a neighbour comparison on the tracker's
arrays (20k-150k ids, 1-8 ms vs 0.2-1.2 ms on this box), and np.isin of two sorted sets is one
searchsorted. The results equal np.unique's: ascending, each id once.
"""

from __future__ import annotations

import numpy as np


def _first_of_runs(s: np.ndarray) -> np.ndarray:
    first = np.empty(len(s), bool)
    if len(s):
        first[0] = True
        np.not_equal(s[1:], s[:-1], out=first[1:])
    return first


def sorted_unique(ids: np.ndarray) -> np.ndarray:
    """np.unique(ids) for a 1-D integer array."""
    s = np.sort(np.asarray(ids).ravel())
    return s[_first_of_runs(s)]


def sorted_unique_counts(ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """np.unique(ids, return_counts=True) for a 1-D integer array."""
    s = np.sort(np.asarray(ids).ravel())
    starts = np.flatnonzero(_first_of_runs(s))
    return s[starts], np.diff(np.append(starts, len(s)))


def not_in_sorted(ids: np.ndarray, sorted_set: np.ndarray) -> np.ndarray:
    """Mask of the ids that are not in sorted_set (ascending): ~np.isin(ids, sorted_set)."""
    if len(sorted_set) == 0:
        return np.ones(len(ids), bool)
    at = np.minimum(np.searchsorted(sorted_set, ids), len(sorted_set) - 1)
    return sorted_set[at] != ids


class IdTally:
    """How often each point id occurred over many arrays (the frames since the last keyframe), in
    memory bounded by the distinct ids: every `fold_every` arrays are folded into (ids, counts).
    Without a keyframe for a long time (a mapper that never accepts one) a plain list of every
    frame's ids grows ~16 KB a frame, forever. counts() is the same whether or when it folded."""

    def __init__(self, fold_every: int = 32):
        self.fold_every = fold_every
        self._arrays: list[np.ndarray] = []
        self._ids = np.zeros(0, np.int64)
        self._n = np.zeros(0, np.int64)

    def append(self, ids: np.ndarray) -> None:
        self._arrays.append(np.asarray(ids, dtype=np.int64).ravel())
        if len(self._arrays) >= self.fold_every:
            self._fold()

    def _fold(self) -> None:
        ids = np.concatenate([self._ids, *self._arrays])
        n = np.concatenate([self._n, np.ones(len(ids) - len(self._ids), np.int64)])
        order = np.argsort(ids, kind="stable")
        ids, n = ids[order], n[order]
        starts = np.flatnonzero(_first_of_runs(ids))
        self._ids, self._n = ids[starts], (np.add.reduceat(n, starts) if len(ids) else n)
        self._arrays = []

    def counts(self) -> dict[int, int]:
        """{id: occurrences} over everything appended since the last clear()."""
        if self._arrays:
            self._fold()
        return dict(zip(self._ids.tolist(), self._n.tolist()))

    def clear(self) -> None:
        self._arrays = []
        self._ids = np.zeros(0, np.int64)
        self._n = np.zeros(0, np.int64)

    def held(self) -> int:
        """Ids held now (the memory it takes, in int64s)."""
        return len(self._ids) + sum(len(a) for a in self._arrays)
