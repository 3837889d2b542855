import numpy as np

from hetslam.tracking.id_sets import not_in_sorted, sorted_unique, sorted_unique_counts


def test_id_sets_equal_numpy_set_functions():
    rng = np.random.default_rng(0)
    for n in (0, 1, 2, 17, 5000):
        ids = (1 << 40) + rng.integers(0, max(n // 3, 1), n)
        u = np.unique(ids)
        np.testing.assert_array_equal(sorted_unique(ids), u)
        got_u, got_n = sorted_unique_counts(ids)
        want_u, want_n = np.unique(ids, return_counts=True)
        np.testing.assert_array_equal(got_u, want_u)
        np.testing.assert_array_equal(got_n, want_n)
        other = np.unique(rng.integers((1 << 40) - 5, (1 << 40) + max(n // 3, 1) + 5, max(n // 2, 1)))
        np.testing.assert_array_equal(not_in_sorted(u, other), ~np.isin(u, other))
        np.testing.assert_array_equal(not_in_sorted(u, other[:0]), np.ones(len(u), bool))
