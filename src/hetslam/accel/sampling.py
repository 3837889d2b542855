"""The specified sample-set generator: the same seed gives the same sets on every machine and backend.

Specification (numpy >= 1.26 Generator semantics): rng = numpy.random.default_rng(seed). For each
position j = 0..7, r_j = rng.integers(0, n - j, size=iterations) (one draw per iteration, all
iterations at once). Each iteration then does ORB-SLAM2's swap-remove draw (Initializer's
constructor of mvSets): the available list starts as 0..n-1; take available[r_j], then move the
last available entry into slot r_j and drop the last. So the 8 indices of a set are distinct.
"""

from __future__ import annotations

import numpy as np

from hetslam.accel.errors import AccelJobError

SAMPLE_SIZE = 8


def sample_sets(n_matches: int, iterations: int, seed: int) -> np.ndarray:
    """(iterations, 8) int32 match indices, distinct within each set (see the module docstring)."""
    if n_matches < SAMPLE_SIZE:
        raise AccelJobError(f"sample_sets: {n_matches} matches, at least 8 needed")
    if iterations < 1:
        raise AccelJobError(f"sample_sets: iterations={iterations}, at least 1 needed")
    rng = np.random.default_rng(seed)
    # every draw first (the draws do not depend on the lists): r[:, j] is the slot taken at step j.
    # One call with per-position bounds consumes the stream exactly as the 8 calls of the
    # specification do (element by element, position-major); test_accel_reference checks it.
    r = rng.integers(0, (n_matches - np.arange(SAMPLE_SIZE))[:, None], size=(SAMPLE_SIZE, iterations)).T
    # The swap-remove only ever changes a slot that was drawn (slot r_i gets the last entry); a
    # later step reads a changed slot only by drawing the same slot again. So an iteration whose 8
    # draws are distinct takes exactly its draws (the common case when n >> 8: ~1.4 % of the
    # iterations repeat a draw at n = 2000); the others are drawn by the literal loop.
    srt = np.sort(r, axis=1)
    rows = np.flatnonzero((srt[:, 1:] == srt[:, :-1]).any(axis=1))
    sets = r.astype(np.int32, order="C")  # r is a transposed view: C order for the device copy
    if rows.size > 32:  # few matches: nearly every iteration clashes, do them all at once
        sets[:] = _swap_remove_vectorized(r, n_matches)
    else:
        for i in rows.tolist():
            sets[i] = _swap_remove(r[i].tolist(), n_matches)
    return sets


def _swap_remove(draws: list[int], n: int) -> list[int]:
    """ORB-SLAM2's draw for one iteration: take available[r_j], move the last entry into slot r_j."""
    moved: dict[int, int] = {}  # slot -> the entry now there (slots not in it hold their own index)
    out = []
    for j, s in enumerate(draws):
        out.append(moved.get(s, s))
        tail = n - 1 - j
        moved[s] = moved.get(tail, tail)
    return out


def _swap_remove_vectorized(r: np.ndarray, n: int) -> np.ndarray:
    """_swap_remove for every iteration at once (r: (iterations, 8) draws)."""
    it = r.shape[0]
    sets = np.empty((it, SAMPLE_SIZE), dtype=np.int64)
    slots = np.full((it, SAMPLE_SIZE), -1, dtype=np.int64)
    values = np.zeros((it, SAMPLE_SIZE), dtype=np.int64)

    def available(slot: np.ndarray, n_changed: int) -> np.ndarray:
        v = slot.copy()
        for k in range(n_changed):  # later changes of the same slot win
            v = np.where(slots[:, k] == slot, values[:, k], v)
        return v

    for j in range(SAMPLE_SIZE):
        sets[:, j] = available(r[:, j], j)
        values[:, j] = available(np.full(it, n - 1 - j, dtype=np.int64), j)
        slots[:, j] = r[:, j]
    return sets
