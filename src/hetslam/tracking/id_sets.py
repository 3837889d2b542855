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
