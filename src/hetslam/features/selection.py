"""Choosing matches from flat candidate lists (query, target, distance): best and second best per
query, and one query per target (the nearest), as ORB-SLAM2's matchers do with their loops."""

from __future__ import annotations

import numpy as np

NO_DIST = np.iinfo(np.int32).max  # ORB-SLAM2 starts best / second best at INT_MAX (or 256)
MAX_DIST = 256  # largest Hamming distance of 256-bit descriptors


def best_two(q: np.ndarray, k: np.ndarray, d: np.ndarray, n_queries: int):
    """Per query: (best_k, best_d, second_k, second_d), -1 / NO_DIST where missing. Ties go to the
    lower target index; the second best may have the same distance as the best."""
    best_k = np.full(n_queries, -1, np.int64)
    second_k = np.full(n_queries, -1, np.int64)
    best_d = np.full(n_queries, NO_DIST, np.int64)
    second_d = np.full(n_queries, NO_DIST, np.int64)
    if len(q) == 0:
        return best_k, best_d, second_k, second_d
    # one integer sort by (query, distance, target); np.lexsort is ~10x slower here
    n_k = int(k.max()) + 1
    d = np.minimum(d, MAX_DIST).astype(np.int64)
    order = np.argsort((q.astype(np.int64) * (MAX_DIST + 1) + d) * n_k + k)
    qs = q[order]
    first = np.ones(len(qs), bool)
    first[1:] = qs[1:] != qs[:-1]
    fi = np.flatnonzero(first)
    best_k[qs[fi]] = k[order[fi]]
    best_d[qs[fi]] = d[order[fi]]
    si = fi + 1
    has_second = si < len(qs)
    has_second[has_second] = qs[si[has_second]] == qs[fi[has_second]]
    si = si[has_second]
    second_k[qs[si]] = k[order[si]]
    second_d[qs[si]] = d[order[si]]
    return best_k, best_d, second_k, second_d


def unique_targets(match: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """match (M,) target per query or -1 -> same with every target kept only for its nearest query
    (lower query index on ties), the others set to -1."""
    match = match.copy()
    qi = np.flatnonzero(match >= 0)
    if len(qi) == 0:
        return match
    d = np.minimum(dist[qi], MAX_DIST).astype(np.int64)
    order = np.argsort((match[qi].astype(np.int64) * (MAX_DIST + 1) + d) * len(match) + qi)
    t = match[qi][order]
    loser = np.zeros(len(t), bool)
    loser[1:] = t[1:] == t[:-1]
    match[qi[order[loser]]] = -1
    return match
