"""Place recognition against the simulator's exact ground truth: the `loop` scenario (seed 0, which the
shipped vocabulary was not trained on) ends at its first pose and faces the opposite way half-way."""

import cv2
import numpy as np
import pytest

from hetslam.features.orb_extractor import ORBExtractor
from hetslam.loop.bow_matching import search_by_bow
from hetslam.loop.database import KeyFrameDatabase, loop_min_score
from hetslam.sim import render_scenario
from hetslam.vocab import l1_score, load_default_vocabulary

FRAMES = 48  # 7.7 degrees per frame around the circle; frame 47 = frame 0's pose


@pytest.fixture(scope="module")
def loop_frames(tmp_path_factory):
    out = render_scenario("loop", tmp_path_factory.mktemp("loop"), seed=0, frames=FRAMES)
    extractor = ORBExtractor(1000)
    vocab = load_default_vocabulary()
    frames = []
    for i in range(FRAMES):
        kp = extractor.extract(cv2.imread(str(out / "rgb" / f"{i:06d}.png"), cv2.IMREAD_GRAYSCALE))
        bow, fv = vocab.transform(kp.desc)
        frames.append((kp, bow, fv))
    return frames


def test_same_place_scores_high_other_places_low(loop_frames):
    bow = [f[1] for f in loop_frames]
    revisit = l1_score(bow[0], bow[-1])
    neighbour = l1_score(bow[0], bow[1])
    far = [l1_score(bow[0], bow[i]) for i in range(8, FRAMES - 8)]
    assert revisit > 0.4  # same pose, other image noise
    assert neighbour > 1.5 * max(far)  # 7.7 degrees apart: many features still shared
    assert revisit > 5 * max(far)


def covisible(i, n=FRAMES, span=3):
    """Keyframes of the sequence seen together with i: up to `span` frames before and after (no wrap)."""
    return [j for j in range(i - span, i + span + 1) if 0 <= j < n and j != i]


def test_database_finds_the_revisit_and_nothing_else(loop_frames):
    db = KeyFrameDatabase()
    last = FRAMES - 1
    for i in range(last):
        db.add(i, loop_frames[i][1])
    bow = loop_frames[last][1]
    min_score = loop_min_score(bow, [loop_frames[j][1] for j in covisible(last) if j in db])
    cands = db.detect_loop_candidates(last, bow, covisible(last), min_score, lambda k: covisible(k))
    assert cands and cands[0] in (0, 1)
    assert all(c <= 3 for c in cands)
    # half-way round the camera looks the other way: no keyframe far from it is a candidate
    mid = FRAMES // 2
    cands_mid = db.detect_loop_candidates(mid, loop_frames[mid][1], covisible(mid),
                                          loop_min_score(loop_frames[mid][1], [loop_frames[j][1] for j in covisible(mid)]),
                                          lambda k: covisible(k))
    assert cands_mid == []


def test_relocalization_candidates_of_a_revisit(loop_frames):
    db = KeyFrameDatabase()
    for i in range(0, FRAMES - 1, 2):
        db.add(i, loop_frames[i][1])
    cands = db.detect_relocalization_candidates(loop_frames[FRAMES - 1][1], lambda k: covisible(k))
    assert cands[0] in (0, 2) and all(c <= 4 or c >= FRAMES - 5 for c in cands)
    db.erase(0)
    assert 0 not in db and 0 not in db.detect_relocalization_candidates(loop_frames[FRAMES - 1][1], lambda k: [])


def test_search_by_bow_matches_the_same_pixels(loop_frames):
    (kp1, _, fv1), (kp2, _, fv2) = loop_frames[0], loop_frames[-1]
    i1, i2 = search_by_bow(kp1.desc, fv1, kp2.desc, fv2, angles1=kp1.angle, angles2=kp2.angle)
    assert len(i1) > 200
    assert len(np.unique(i2)) == len(i2)  # one-to-one
    same_pose_error = np.linalg.norm(kp1.uv[i1] - kp2.uv[i2], axis=1)
    assert np.mean(same_pose_error < 3.0) > 0.95
    # restricted to the shared nodes, every match's distance is below the threshold and passes the ratio
    d = np.unpackbits(kp1.desc[i1] ^ kp2.desc[i2], axis=1).sum(1)
    assert d.max() < 50
