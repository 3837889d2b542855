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
    sets = np.empty((iterations, SAMPLE_SIZE), dtype=np.int64)
    # the available list of each iteration, stored sparsely: slot -> value for the slots changed so far
    slots = np.full((iterations, SAMPLE_SIZE), -1, dtype=np.int64)
    values = np.zeros((iterations, SAMPLE_SIZE), dtype=np.int64)

    def available(slot: np.ndarray, n_changed: int) -> np.ndarray:
        v = slot.copy()
        for k in range(n_changed):  # later changes of the same slot win
            v = np.where(slots[:, k] == slot, values[:, k], v)
        return v

    for j in range(SAMPLE_SIZE):
        r = rng.integers(0, n_matches - j, size=iterations)
        sets[:, j] = available(r, j)
        last = available(np.full(iterations, n_matches - 1 - j, dtype=np.int64), j)
        slots[:, j] = r
        values[:, j] = last
    return sets.astype(np.int32)
