"""KeyFrameDatabase rules on hand-made bags of words (ORB-SLAM2 KeyFrameDatabase)."""

import pytest

from hetslam.loop.database import KeyFrameDatabase, KeyFrameDatabaseError, loop_min_score


def bow(*words):
    return {w: 1.0 / len(words) for w in words}


def no_neighbours(kf):
    return []


def test_inverted_index_add_erase():
    db = KeyFrameDatabase()
    db.add(1, bow(10, 11))
    db.add(2, bow(11, 12))
    assert db.keyframes_with_word(11) == [1, 2] and len(db) == 2
    db.erase(1)
    assert db.keyframes_with_word(11) == [2] and db.keyframes_with_word(10) == []
    with pytest.raises(KeyFrameDatabaseError, match="not in the database"):
        db.erase(1)
    with pytest.raises(KeyFrameDatabaseError, match="already"):
        db.add(2, bow(1))
    db.clear()
    assert len(db) == 0 and db.keyframes_with_word(12) == []


def test_common_words_threshold_and_covisible_exclusion():
    db = KeyFrameDatabase()
    db.add(1, bow(*range(10)))          # shares 10 words with the query
    db.add(2, bow(*range(8), 50, 51))   # shares 8 <= 0.8 * 10: never scored
    db.add(3, bow(*range(9), 60))       # shares 9 > 8: scored
    db.add(4, bow(*range(10)))          # covisible with the query: left out
    query = bow(*range(10))
    # kf 3 scores 0.9 > 0.75 x 1.0: both kept, best first
    assert db.detect_loop_candidates(99, query, covisible_ids=[4], min_score=0.0, best_covisibles=no_neighbours) == [1, 3]
    assert db.detect_loop_candidates(99, query, [4], min_score=0.95, best_covisibles=no_neighbours) == [1]
    # without kf 1 the largest share is 9 (kf 3), so kf 2 (8 > 7.2) is scored too; 3 scores higher
    db.erase(1)
    assert db.detect_loop_candidates(99, query, [4], 0.0, no_neighbours) == [3, 2]
    assert db.detect_loop_candidates(99, query, [4], min_score=0.85, best_covisibles=no_neighbours) == [3]
    assert db.detect_loop_candidates(99, query, [2, 3, 4], 0.0, no_neighbours) == []


def test_accumulated_group_score_keeps_strong_groups():
    db = KeyFrameDatabase()
    # group A: kfs 1, 2, 3 covisible, each sharing half of the query's words
    for kf in (1, 2, 3):
        db.add(kf, bow(*range(10), *range(100 + 10 * kf, 110 + 10 * kf)))
    # kf 7: a lone keyframe scoring slightly higher than any single member of group A
    db.add(7, bow(*range(11), *range(200, 209)))
    groups = {1: [2, 3], 2: [1, 3], 3: [1, 2], 7: []}
    query = bow(*range(20))
    out = db.scored_candidates(query, (), None, lambda k: groups[k])
    scores = dict(out)
    # each member equals its neighbours' score, so it represents its own group (ORB-SLAM2 keeps the
    # match unless a neighbour scores strictly higher); each accumulates the whole group
    assert set(scores) == {1, 2, 3}
    assert all(s == pytest.approx(3 * 0.5) for s in scores.values())
    # the lone keyframe's accumulated score 0.55 is below 0.75 x 1.5: not a candidate
    assert db.detect_relocalization_candidates(query, lambda k: groups[k]) == [1, 2, 3]
    # without covisibility every keyframe stands alone and the best single score wins
    assert db.detect_relocalization_candidates(query, no_neighbours)[0] == 7


def test_loop_min_score():
    q = bow(1, 2, 3, 4)
    assert loop_min_score(q, [bow(1, 2, 3, 4), bow(1, 2, 8, 9)]) == pytest.approx(0.5)
    assert loop_min_score(q, []) == 1.0


def test_empty_database_and_query():
    db = KeyFrameDatabase()
    assert db.detect_relocalization_candidates(bow(1), no_neighbours) == []
    db.add(1, bow(1))
    assert db.detect_loop_candidates(2, {}, [], 0.0, no_neighbours) == []
    with pytest.raises(KeyFrameDatabaseError):
        db.bow(5)


def _reference_scored_candidates(bows, query, exclude, min_score, best_covisibles):
    """The database query as it was before the inverted file became arrays (one dict lookup per
    posting, l1_score per kept keyframe): the new query must return the same candidates."""
    from collections import Counter

    from hetslam.vocab.scoring import l1_score

    words = Counter()
    for kf, b in bows.items():
        n = sum(1 for w in query if w in b)
        if n and kf not in exclude:
            words[kf] = n
    if not words:
        return []
    min_common = 0.8 * max(words.values())
    scores = {kf: l1_score(query, bows[kf]) for kf, n in words.items() if n > min_common}
    matches = scores if min_score is None else {kf: s for kf, s in scores.items() if s >= min_score}
    if not matches:
        return []
    best_of_group = {}
    for kf, s in matches.items():
        acc, best_kf, best_s = s, kf, s
        for nb in best_covisibles(kf)[:10]:
            s_nb = scores.get(nb)
            if s_nb is None or nb == kf:
                continue
            acc += s_nb
            if s_nb > best_s:
                best_kf, best_s = nb, s_nb
        best_of_group[best_kf] = max(acc, best_of_group.get(best_kf, 0.0))
    keep = 0.75 * max(best_of_group.values())
    return sorted([(k, a) for k, a in best_of_group.items() if a > keep], key=lambda p: (-p[1], p[0]))


def test_array_query_equals_the_reference_on_random_databases():
    import numpy as np

    rng = np.random.default_rng(0)
    for trial in range(30):
        n_kf, n_words = int(rng.integers(5, 60)), int(rng.integers(20, 400))
        bows = {}
        db = KeyFrameDatabase()
        for kf in rng.permutation(1000)[:n_kf].tolist():
            ws = rng.choice(n_words, size=int(rng.integers(1, min(60, n_words))), replace=False)
            v = rng.random(len(ws))
            bows[kf] = dict(zip(ws.tolist(), (v / v.sum()).tolist()))
            db.add(kf, bows[kf])
        for kf in list(bows)[: n_kf // 5]:  # erased keyframes leave no trace
            db.erase(kf)
            del bows[kf]
        ids = list(bows)
        covis = {k: [int(j) for j in rng.choice(ids, size=min(len(ids), 12), replace=False) if j != k] for k in ids}
        ws = rng.choice(n_words, size=int(rng.integers(1, min(80, n_words))), replace=False)
        v = rng.random(len(ws))
        query = dict(zip(ws.tolist(), (v / v.sum()).tolist()))
        exclude = set(rng.choice(ids, size=len(ids) // 4, replace=False).tolist()) if ids else set()
        for min_score in (None, 0.0, float(rng.uniform(0, 0.3))):
            got = db.scored_candidates(query, exclude, min_score, lambda k: covis[k])
            want = _reference_scored_candidates(bows, query, exclude, min_score, lambda k: covis[k])
            assert [k for k, _ in got] == [k for k, _ in want], (trial, min_score)
            assert np.allclose([a for _, a in got], [a for _, a in want], rtol=0, atol=1e-12)
        q = db.query(query)
        for k, s in q.score_of(ids).items():  # the vectorized L1 score is DBoW2's
            from hetslam.vocab.scoring import l1_score

            assert s == pytest.approx(l1_score(query, bows[k]), abs=1e-12)
        assert db.loop_min_score(q, covis[ids[0]]) == pytest.approx(loop_min_score(query, [bows[k] for k in covis[ids[0]]]))
