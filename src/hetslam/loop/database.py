"""Keyframe database: the inverted index of ORB-SLAM2's KeyFrameDatabase (word -> keyframes holding it)
with its two queries, loop candidates and relocalization candidates.

Both queries follow KeyFrameDatabase::DetectLoopCandidates / DetectRelocalizationCandidates:
1. keyframes sharing at least one word with the query (loop: not connected to the query keyframe,
   ORB-SLAM2's GetConnectedKeyFrames: every keyframe sharing a map point with it) and the number of
   words each shares;
2. only those sharing more than 0.8 x the largest number are scored (L1 score); loop: scores below
   min_score are not kept as matches;
3. each kept match accumulates the scores of its (up to 10) best covisible keyframes that were scored
   in step 2, and is represented by the best-scoring keyframe of that group;
4. groups whose accumulated score exceeds 0.75 x the best accumulated score give the candidates.

The inverted file is held as arrays: one posting (word, keyframe slot, weight) per word of each
keyframe, sorted by word. A query finds its words' postings with two binary searches and gets, for
every keyframe at once, the number of shared words (a bincount of the slots) and the DBoW2 L1 score
(a bincount of min(query weight, keyframe weight): for L1-normalised non-negative vectors
1 - 0.5 |v - w|_1 is the sum over the common words of min(v, w), hetslam.vocab.scoring). The cost is
one pass over the postings of the query's words, as ORB-SLAM2's loop over mvInvertedFile, without a
Python step per posting.

Covisibility lives in the map, not here: queries take `best_covisibles(kf_id) -> ids`, ORB-SLAM2's
GetBestCovisibilityKeyFrames(10) (e.g. `lambda i: map.best_covisibles(i, 10)`).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from typing import Callable, Iterable, Mapping, Sequence

import numpy as np

from hetslam.errors import HetslamError

COMMON_WORDS_RATIO = 0.8    # minCommonWords = 0.8 * maxCommonWords
ACCUMULATED_RATIO = 0.75    # minScoreToRetain = 0.75 * bestAccScore
COVISIBLE_NEIGHBOURS = 10   # GetBestCovisibilityKeyFrames(10)

BestCovisibles = Callable[[int], Sequence[int]]


class KeyFrameDatabaseError(HetslamError):
    """A keyframe database call refers to an unknown keyframe or adds one twice."""


def bow_arrays(bow: Mapping[int, float]) -> tuple[np.ndarray, np.ndarray]:
    """(words (n,) int64, weights (n,) float64) of a bag of words, in its key order."""
    n = len(bow)
    return np.fromiter(bow.keys(), np.int64, n), np.fromiter(bow.values(), np.float64, n)


@dataclass(frozen=True)
class WordQuery:
    """One query against the database: per keyframe holding a query word, the shared word count and
    the L1 score (kf_ids, common (K,) int64, scores (K,) float64), keyframes in slot (insertion) order."""

    kf_ids: np.ndarray
    common: np.ndarray
    scores: np.ndarray

    def score_of(self, kf_ids: Iterable[int]) -> dict[int, float]:
        """{kf: L1 score with the query} for the given keyframes (0.0 for one sharing no word)."""
        pos = {int(k): i for i, k in enumerate(self.kf_ids.tolist())}
        return {int(k): float(self.scores[pos[int(k)]]) if int(k) in pos else 0.0 for k in kf_ids}


class KeyFrameDatabase:
    """add(kf_id, bow) / erase(kf_id) / the two candidate queries. bow: {word: weight} (L1-normalised,
    from hetslam.vocab.Vocabulary.transform)."""

    def __init__(self) -> None:
        self.clear()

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
        slot = len(self._slot_kf)  # slots are never reused, so within a word the postings stay by age
        self._slot_of[kf_id] = slot
        self._slot_kf.append(kf_id)
        words, weights = bow_arrays(bow)
        order = np.argsort(words, kind="stable")
        words, weights = words[order], weights[order]
        # after the word's existing postings: they are older
        at = np.searchsorted(self._word, words, side="right")
        self._word = np.insert(self._word, at, words)
        self._slot = np.insert(self._slot, at, slot)
        self._weight = np.insert(self._weight, at, weights)

    def erase(self, kf_id: int) -> None:
        if kf_id not in self._bows:
            raise KeyFrameDatabaseError(f"cannot erase keyframe {kf_id}: it is not in the database")
        del self._bows[kf_id]
        slot = self._slot_of.pop(kf_id)
        self._slot_kf[slot] = -1
        keep = self._slot != slot
        self._word, self._slot, self._weight = self._word[keep], self._slot[keep], self._weight[keep]

    def clear(self) -> None:
        # the inverted file: one posting (word, slot, weight) per word of each keyframe, sorted by word
        # and, within a word, by slot (age); a keyframe's slot never changes
        self._word = np.zeros(0, np.int64)
        self._slot = np.zeros(0, np.int64)
        self._weight = np.zeros(0, np.float64)
        self._bows: dict[int, Mapping[int, float]] = {}
        self._slot_of: dict[int, int] = {}
        self._slot_kf: list[int] = []  # slot -> kf id, -1 once erased

    def keyframes_with_word(self, word: int) -> list[int]:
        lo, hi = np.searchsorted(self._word, [word, word + 1])
        return [self._slot_kf[s] for s in self._slot[lo:hi].tolist()]

    def query(self, bow: Mapping[int, float]) -> WordQuery:
        """Shared word counts and L1 scores of every keyframe holding a word of bow (vectorized)."""
        if not bow or not self._bows:
            return WordQuery(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0))
        words, weights = bow_arrays(bow)
        lo = np.searchsorted(self._word, words, side="left")
        lens = np.searchsorted(self._word, words, side="right") - lo
        # the postings of every query word, gathered in one index: lo[i] .. lo[i] + lens[i]
        idx = np.repeat(lo - (np.cumsum(lens) - lens), lens) + np.arange(int(lens.sum()))
        slots = self._slot[idx]
        n = len(self._slot_kf)
        common = np.bincount(slots, minlength=n)
        scores = np.bincount(slots, weights=np.minimum(np.repeat(weights, lens), self._weight[idx]), minlength=n)
        used = np.flatnonzero(common)
        return WordQuery(np.asarray(self._slot_kf, np.int64)[used], common[used], scores[used])

    def common_words(self, bow: Mapping[int, float], exclude: Iterable[int] = ()) -> Counter:
        """{kf_id: number of words shared with bow} over the database, leaving out `exclude`."""
        q = self.query(bow)
        counts = Counter(dict(zip(q.kf_ids.tolist(), q.common.tolist())))
        for kf in exclude:
            counts.pop(kf, None)
        return counts

    def detect_loop_candidates(self, kf_id: int, bow: Mapping[int, float], covisible_ids: Iterable[int],
                               min_score: float, best_covisibles: BestCovisibles, query: WordQuery | None = None) -> list[int]:
        """Loop candidates of keyframe kf_id (ORB-SLAM2 DetectLoopCandidates): keyframes not connected
        to it (covisible_ids: its GetConnectedKeyFrames) whose group scores well; best first.
        query: this bow's WordQuery when the caller already made it (loop_min_score_of uses it too)."""
        exclude = set(covisible_ids)
        exclude.add(kf_id)
        return [kf for kf, _ in self.scored_candidates(bow, exclude, min_score, best_covisibles, query)]

    def detect_relocalization_candidates(self, bow: Mapping[int, float], best_covisibles: BestCovisibles) -> list[int]:
        """Relocalization candidates of a frame (ORB-SLAM2 DetectRelocalizationCandidates); best first."""
        return [kf for kf, _ in self.scored_candidates(bow, (), None, best_covisibles)]

    def scored_candidates(self, bow: Mapping[int, float], exclude: Iterable[int], min_score: float | None,
                          best_covisibles: BestCovisibles, query: WordQuery | None = None) -> list[tuple[int, float]]:
        """[(kf_id, accumulated group score)], highest first (ties by kf_id); steps 1-4 of the module doc."""
        q = self.query(bow) if query is None else query
        ex = set(exclude)
        keep = np.array([k not in ex for k in q.kf_ids.tolist()], bool) if ex else np.ones(len(q.kf_ids), bool)
        if not keep.any():
            return []
        kf_ids, common, sc = q.kf_ids[keep], q.common[keep], q.scores[keep]
        min_common = COMMON_WORDS_RATIO * int(common.max())
        scored = common > min_common
        scores = dict(zip(kf_ids[scored].tolist(), sc[scored].tolist()))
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
        keep_acc = ACCUMULATED_RATIO * max(best_of_group.values())
        out = [(kf, acc) for kf, acc in best_of_group.items() if acc > keep_acc]
        return sorted(out, key=lambda p: (-p[1], p[0]))

    def loop_min_score(self, query: WordQuery, covisible_ids: Iterable[int]) -> float:
        """loop_min_score over the covisible keyframes that are in the database, from a query's scores."""
        ids = [k for k in covisible_ids if k in self._bows]
        return min(query.score_of(ids).values(), default=1.0)


def loop_min_score(bow: Mapping[int, float], covisible_bows: Iterable[Mapping[int, float]]) -> float:
    """ORB-SLAM2 DetectLoop's minScore: the lowest score between the keyframe and its covisible
    keyframes (1.0 when it has none, i.e. nothing passes, as ORB-SLAM2's initial minScore = 1)."""
    from hetslam.vocab.scoring import l1_score

    return min((l1_score(bow, b) for b in covisible_bows), default=1.0)
