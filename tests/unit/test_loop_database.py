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
