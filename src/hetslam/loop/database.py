"""Keyframe database: the inverted index of ORB-SLAM2's KeyFrameDatabase (word -> keyframes holding it)
with its two queries, loop candidates and relocalization candidates.

Both queries follow KeyFrameDatabase::DetectLoopCandidates / DetectRelocalizationCandidates:
1. keyframes sharing at least one word with the query (loop: not covisible with the query keyframe)
   and the number of words each shares;
2. only those sharing more than 0.8 x the largest number are scored (L1 score); loop: scores below
   min_score are not kept as matches;
3. each kept match accumulates the scores of its (up to 10) best covisible keyframes that were scored
   in step 2, and is represented by the best-scoring keyframe of that group;
4. groups whose accumulated score exceeds 0.75 x the best accumulated score give the candidates.

Covisibility lives in the map, not here: queries take `best_covisibles(kf_id) -> ids`, ORB-SLAM2's
GetBestCovisibilityKeyFrames(10) (e.g. `lambda i: map.best_covisibles(i, 10)`).
"""

from __future__ import annotations

from collections import Counter
from typing import Callable, Iterable, Mapping, Sequence

from hetslam.errors import HetslamError
from hetslam.vocab.scoring import l1_score

COMMON_WORDS_RATIO = 0.8    # minCommonWords = 0.8 * maxCommonWords
ACCUMULATED_RATIO = 0.75    # minScoreToRetain = 0.75 * bestAccScore
COVISIBLE_NEIGHBOURS = 10   # GetBestCovisibilityKeyFrames(10)

BestCovisibles = Callable[[int], Sequence[int]]


class KeyFrameDatabaseError(HetslamError):
    """A keyframe database call refers to an unknown keyframe or adds one twice."""


class KeyFrameDatabase:
    """add(kf_id, bow) / erase(kf_id) / the two candidate queries. bow: {word: weight} (L1-normalised,
    from hetslam.vocab.Vocabulary.transform)."""

    def __init__(self) -> None:
        self._inverted: dict[int, dict[int, None]] = {}  # word -> keyframes (insertion-ordered set)
        self._bows: dict[int, Mapping[int, float]] = {}

    def __len__(self) -> int:
        return len(self._bows)

    def __contains__(self, kf_id: int) -> bool:
        return kf_id in self._bows

    def bow(self, kf_id: int) -> Mapping[int, float]:
        try:
            return self._bows[kf_id]
        except KeyError:
            raise KeyFrameDatabaseError(f"keyframe {kf_id} is not in the database") from None

    def add(self, kf_id: int, bow: Mapping[int, float]) -> None:
        if kf_id in self._bows:
            raise KeyFrameDatabaseError(f"keyframe {kf_id} is already in the database")
        self._bows[kf_id] = dict(bow)
        for w in bow:
            self._inverted.setdefault(w, {})[kf_id] = None

    def erase(self, kf_id: int) -> None:
        bow = self._bows.pop(kf_id, None)
        if bow is None:
            raise KeyFrameDatabaseError(f"cannot erase keyframe {kf_id}: it is not in the database")
        for w in bow:
            holders = self._inverted[w]
            del holders[kf_id]
            if not holders:
                del self._inverted[w]

    def clear(self) -> None:
        self._inverted.clear()
        self._bows.clear()

    def keyframes_with_word(self, word: int) -> list[int]:
        return list(self._inverted.get(word, ()))

    def common_words(self, bow: Mapping[int, float], exclude: Iterable[int] = ()) -> Counter:
        """{kf_id: number of words shared with bow} over the database, leaving out `exclude`."""
        counts: Counter = Counter()
        for w in bow:
            holders = self._inverted.get(w)
            if holders:
                counts.update(holders.keys())
        for kf in exclude:
            counts.pop(kf, None)
        return counts

    def detect_loop_candidates(self, kf_id: int, bow: Mapping[int, float], covisible_ids: Iterable[int],
                               min_score: float, best_covisibles: BestCovisibles) -> list[int]:
        """Loop candidates of keyframe kf_id (ORB-SLAM2 DetectLoopCandidates): keyframes that are not
        covisible with it (covisible_ids, its GetConnectedKeyFrames) whose group scores well; best first."""
        exclude = set(covisible_ids)
        exclude.add(kf_id)
        return [kf for kf, _ in self.scored_candidates(bow, exclude, min_score, best_covisibles)]

    def detect_relocalization_candidates(self, bow: Mapping[int, float], best_covisibles: BestCovisibles) -> list[int]:
        """Relocalization candidates of a frame (ORB-SLAM2 DetectRelocalizationCandidates); best first."""
        return [kf for kf, _ in self.scored_candidates(bow, (), None, best_covisibles)]

    def scored_candidates(self, bow: Mapping[int, float], exclude: Iterable[int], min_score: float | None,
                          best_covisibles: BestCovisibles) -> list[tuple[int, float]]:
        """[(kf_id, accumulated group score)], highest first (ties by kf_id); steps 1-4 of the module doc."""
        words = self.common_words(bow, exclude)
        if not words:
            return []
        min_common = COMMON_WORDS_RATIO * max(words.values())
        scores = {kf: l1_score(bow, self._bows[kf]) for kf, n in words.items() if n > min_common}
        matches = scores if min_score is None else {kf: s for kf, s in scores.items() if s >= min_score}
        if not matches:
            return []
        best_of_group: dict[int, float] = {}
        for kf, s in matches.items():
            acc, best_kf, best_s = s, kf, s
            for nb in best_covisibles(kf)[:COVISIBLE_NEIGHBOURS]:
                s_nb = scores.get(nb)  # scored in this query, i.e. sharing > min_common words
                if s_nb is None or nb == kf:
                    continue
                acc += s_nb
                if s_nb > best_s:
                    best_kf, best_s = nb, s_nb
            best_of_group[best_kf] = max(acc, best_of_group.get(best_kf, 0.0))
        keep = ACCUMULATED_RATIO * max(best_of_group.values())
        out = [(kf, acc) for kf, acc in best_of_group.items() if acc > keep]
        return sorted(out, key=lambda p: (-p[1], p[0]))


def loop_min_score(bow: Mapping[int, float], covisible_bows: Iterable[Mapping[int, float]]) -> float:
    """ORB-SLAM2 DetectLoop's minScore: the lowest score between the keyframe and its covisible
    keyframes (1.0 when it has none, i.e. nothing passes, as ORB-SLAM2's initial minScore = 1)."""
    return min((l1_score(bow, b) for b in covisible_bows), default=1.0)
