"""DBoW2 L1 scoring between two L1-normalised bags of words (Nister & Stewenius 2006, DBoW2 L1Scoring).

s(v1, v2) = 1 - 0.5 |v1 - v2|_1, which for non-negative L1-normalised vectors equals the sum over
the common words of min(v1[w], v2[w]) (|a| + |b| - |a - b| = 2 min(a, b)): only common words are
visited. 1 for identical bags, 0 for bags without a common word.
"""

from __future__ import annotations

from typing import Mapping


def l1_score(v1: Mapping[int, float], v2: Mapping[int, float]) -> float:
    if len(v2) < len(v1):
        v1, v2 = v2, v1
    s = 0.0
    for w, a in v1.items():
        b = v2.get(w)
        if b is not None:
            s += a if a < b else b
    return s


score = l1_score  # the name DBoW2 and ORB-SLAM2 use (mpORBvocabulary->score)
