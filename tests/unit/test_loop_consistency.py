"""ORB-SLAM2 DetectLoop consistent groups over consecutive keyframes."""

from hetslam.loop.consistency import ConsistentGroup, check_consistency


def test_candidate_accepted_after_three_consistent_keyframes():
    groups = []
    accepted_at = None
    # the revisit: keyframes 100..104 each find a candidate in the neighbourhood of old keyframe 10
    for step, cand in enumerate([10, 11, 10, 12, 11]):
        accepted, groups = check_consistency([(cand, [cand - 1, cand + 1])], groups)
        if accepted and accepted_at is None:
            accepted_at = step
            assert accepted == [cand]
    assert accepted_at == 3  # consistency 0, 1, 2, 3 -> accepted on the fourth keyframe
    assert groups[0].consistency == 4


def test_inconsistent_candidates_restart_and_empty_resets():
    accepted, groups = check_consistency([(10, [9, 11])], [])
    accepted, groups = check_consistency([(50, [49, 51])], groups)  # shares nothing with {9, 10, 11}
    assert accepted == [] and groups == [ConsistentGroup(frozenset({49, 50, 51}), 0)]
    accepted, groups = check_consistency([], groups)
    assert accepted == [] and groups == []


def test_a_previous_group_extends_only_one_new_group():
    prev = [ConsistentGroup(frozenset({1, 2, 3}), 2)]
    accepted, groups = check_consistency([(2, [1]), (3, [4])], prev)
    # both candidates touch the previous group and both reach 3, but only the first adds a group
    assert accepted == [2, 3]
    assert groups == [ConsistentGroup(frozenset({1, 2}), 3)]
