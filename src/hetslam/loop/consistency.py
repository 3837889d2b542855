"""Covisibility consistency of loop candidates over consecutive keyframes (ORB-SLAM2
LoopClosing::DetectLoop, after the database query).

A candidate's group is the candidate and its connected (covisible) keyframes. A group is consistent
with a group of the previous keyframe's check when they share a keyframe; its consistency is then the
previous group's plus one. A candidate is accepted once its group reaches `threshold` consistent
checks in a row (ORB-SLAM2 mnCovisibilityConsistencyTh = 3). A previous group extends at most one
new group; a candidate consistent with no previous group starts a new group at 0. The state between
calls is the returned list of groups: pass it back in on the next keyframe.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Sequence

CONSISTENCY_THRESHOLD = 3


@dataclass(frozen=True)
class ConsistentGroup:
    keyframes: frozenset[int]
    consistency: int


def check_consistency(candidates: Sequence[tuple[int, Iterable[int]]], previous: Sequence[ConsistentGroup],
                      threshold: int = CONSISTENCY_THRESHOLD) -> tuple[list[int], list[ConsistentGroup]]:
    """(accepted candidates, groups for the next call).

    candidates: [(candidate kf id, its connected keyframe ids)] in the order the database gave them;
    previous: the groups this function returned for the previous keyframe ([] at start and after a
    keyframe without candidates, as ORB-SLAM2 clears mvConsistentGroups then).
    """
    if not candidates:
        return [], []
    extended = [False] * len(previous)
    current: list[ConsistentGroup] = []
    accepted: list[int] = []
    for kf, connected in candidates:
        group = frozenset(connected) | {kf}
        consistent_for_some = False
        enough = False
        for i, prev in enumerate(previous):
            if group.isdisjoint(prev.keyframes):
                continue
            consistent_for_some = True
            consistency = prev.consistency + 1
            if not extended[i]:
                current.append(ConsistentGroup(group, consistency))
                extended[i] = True  # a previous group extends only one group of this keyframe
            if consistency >= threshold and not enough:
                accepted.append(kf)
                enough = True
        if not consistent_for_some:
            current.append(ConsistentGroup(group, 0))
    return accepted, current
