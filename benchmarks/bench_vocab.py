"""Vocabulary and place-recognition timings, as a table.

    .venv/bin/python benchmarks/bench_vocab.py [--repeat 20] [--train-images 60]

Rows: load of the shipped vocabulary (and its size), transform of one image's ORB descriptors,
L1 score of two bags of words, a keyframe-database loop query over the `loop` scenario, SearchByBoW
between the first and last (same-pose) frames, and training a k=10 L=5 vocabulary on simulator
renders. Median and minimum over the repeats; the machine is shared, so compare rows of one run.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from hetslam.features import ORBExtractor
from hetslam.loop import KeyFrameDatabase, loop_min_score, search_by_bow
from hetslam.sim import render_scenario
from hetslam.vocab import default_vocabulary_path, l1_score, load_default_vocabulary, train_vocabulary


def timed(fn, repeat):
    ts = []
    out = None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t)
    return np.median(ts) * 1e3, np.min(ts) * 1e3, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=20)
    ap.add_argument("--train-images", type=int, default=60, help="images for the training row (0: skip it)")
    args = ap.parse_args()

    rows = []
    path = default_vocabulary_path()
    med, mn, vocab = timed(load_default_vocabulary, max(3, args.repeat // 4))
    rows.append((f"load shipped vocabulary ({path.stat().st_size / 1e6:.2f} MB, {vocab.n_words} words)", med, mn))

    extractor = ORBExtractor(1000)
    with tempfile.TemporaryDirectory() as tmp:
        out = render_scenario("loop", Path(tmp) / "loop", seed=0, frames=60)
        kps = [extractor.extract(cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)) for p in sorted((out / "rgb").glob("*.png"))]
    med, mn, (bow0, fv0) = timed(lambda: vocab.transform(kps[0].desc), args.repeat)
    rows.append((f"transform ({len(kps[0].desc)} descriptors)", med, mn))
    bows = [vocab.transform(k.desc) for k in kps]
    med, mn, _ = timed(lambda: l1_score(bows[0][0], bows[1][0]), args.repeat * 10)
    rows.append(("L1 score of two bags of words", med, mn))

    db = KeyFrameDatabase()
    for i, (b, _) in enumerate(bows[:-1]):
        db.add(i, b)
    last = len(bows) - 1
    covis = [last - 1, last - 2, last - 3]
    min_score = loop_min_score(bows[last][0], [bows[j][0] for j in covis])

    def query():
        return db.detect_loop_candidates(last, bows[last][0], covis, min_score,
                                         lambda k: [j for j in range(k - 3, k + 4) if 0 <= j < last and j != k])

    med, mn, cands = timed(query, args.repeat)
    rows.append((f"loop query, {len(db)} keyframes (candidates {cands})", med, mn))
    k1, k2 = kps[0], kps[-1]
    med, mn, (i1, _) = timed(lambda: search_by_bow(k1.desc, bows[0][1], k2.desc, bows[-1][1],
                                                    angles1=k1.angle, angles2=k2.angle), args.repeat)
    rows.append((f"SearchByBoW first/last frame ({len(i1)} matches)", med, mn))

    if args.train_images > 0:
        descs = [k.desc for k in kps[: args.train_images]]
        t = time.perf_counter()
        trained = train_vocabulary(descs, k=10, levels=5)
        ms = (time.perf_counter() - t) * 1e3
        rows.append((f"train k=10 L=5 on {len(descs)} images, {sum(map(len, descs))} descriptors "
                     f"({trained.n_words} words)", ms, ms))

    width = max(len(r[0]) for r in rows)
    print(f"{'what':<{width}}  {'median ms':>10}  {'min ms':>10}")
    for name, med, mn in rows:
        print(f"{name:<{width}}  {med:>10.3f}  {mn:>10.3f}")


if __name__ == "__main__":
    main()
