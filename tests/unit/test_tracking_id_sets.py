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


def test_id_tally_counts_equal_the_plain_concatenation_and_memory_stays_bounded():
    from hetslam.tracking.id_sets import IdTally

    rng = np.random.default_rng(3)
    arrays = [np.unique(rng.integers(0, 500, rng.integers(0, 300))) for _ in range(1000)]
    tally = IdTally(fold_every=32)
    for a in arrays:
        tally.append(a)
        assert tally.held() <= 500 + 32 * 300  # the distinct ids plus one fold's worth, however many frames
    ids, n = np.unique(np.concatenate(arrays), return_counts=True)
    assert tally.counts() == dict(zip(ids.tolist(), n.tolist()))
    assert list(tally.counts()) == sorted(tally.counts())  # ascending, as before
    tally.clear()
    assert tally.counts() == {} and tally.held() == 0
    tally.append(np.zeros(0, np.int64))
    assert tally.counts() == {}
