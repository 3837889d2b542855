"""Times of ORB extraction and of the matchers on two KITTI frames (1226x370), as a table.

    .venv/bin/python benchmarks/bench_features.py [--repeat 30] [--frames DIR]

Median and minimum over the repeats; the machine is shared, so compare rows of one run.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import cv2
import numpy as np

from hetslam.features import (
    FeatureGrid, ORBExtractor, hamming_pairs, match_by_descriptors, search_by_projection,
    search_for_initialization, search_for_triangulation_knn,
)
from hetslam.features.descriptors import rbrief_descriptors
from hetslam.features.fast_cells import detection_region
from hetslam.features.orientation import ic_angles
from hetslam.features.quadtree import distribute_quadtree

DEFAULT = Path(__file__).resolve().parents[1] / ".." / "shared" / "datasets" / "kitti07-000-159" / "rgb"


def timed(fn, repeat):
    fn()
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t)
    return np.median(ts) * 1e3, np.min(ts) * 1e3, out


def stages(ex, img):
    """Per-stage times of one extraction (ms)."""
    t = {}
    t0 = time.perf_counter()
    levels = ex.pyramid(img)
    t["pyramid"] = time.perf_counter() - t0
    for k in ("fast", "quadtree", "angle", "rbrief"):
        t[k] = 0.0
    for level, image in enumerate(levels):
        a = time.perf_counter()
        x, y, r, (w, h) = ex._fast.detect(image)
        b = time.perf_counter()
        keep = distribute_quadtree(x, y, r, w, h, int(ex.features_per_level[level]))
        c = time.perf_counter()
        mx, _, my, _ = detection_region(image.shape[1], image.shape[0])
        ang = ic_angles(image, x[keep] + mx, y[keep] + my)
        d = time.perf_counter()
        rbrief_descriptors(ex._engine, image, x[keep] + mx, y[keep] + my, ang)
        e = time.perf_counter()
        t["fast"] += b - a
        t["quadtree"] += c - b
        t["angle"] += d - c
        t["rbrief"] += e - d
    return {k: v * 1e3 for k, v in t.items()}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=30)
    p.add_argument("--frames", type=Path, default=DEFAULT)
    args = p.parse_args()
    imgs = [cv2.imread(str(args.frames / f"{i:06d}.png"), cv2.IMREAD_GRAYSCALE) for i in (0, 1)]
    if any(im is None for im in imgs):
        raise SystemExit(f"frames 000000.png / 000001.png not found in {args.frames}")
    ex = ORBExtractor(2000, 1.2, 8, 20, 7)
    rows = []
    med, mn, k1 = timed(lambda: ex.extract(imgs[0]), args.repeat)
    rows.append(("ORBExtractor.extract (2000, 8 lv, 1.2)", med, mn, f"{len(k1)} keypoints"))
    st = [stages(ex, imgs[0]) for _ in range(args.repeat)]
    for key in st[0]:
        v = [s[key] for s in st]
        rows.append((f"  stage: {key}", float(np.median(v)), float(np.min(v)), ""))
    orb = cv2.ORB_create(2000, 1.2, 8, 19, 0, 2, cv2.ORB_FAST_SCORE, 31, 20)
    med, mn, _ = timed(lambda: orb.detectAndCompute(imgs[0], None), args.repeat)
    rows.append(("  (reference) cv2.ORB detectAndCompute", med, mn, "top-N by score, no spreading"))
    k2 = ex.extract(imgs[1])

    med, mn, g = timed(lambda: FeatureGrid(k2.points, k2.octave, (0, 1226, 0, 370)), args.repeat)
    rows.append(("FeatureGrid build", med, mn, f"{len(k2)} keypoints"))
    med, mn, m = timed(lambda: search_for_initialization(k1, k2, k1.uv.copy(), grid2=g), args.repeat)
    rows.append(("search_for_initialization (window 100)", med, mn, f"{(m >= 0).sum()} matches"))
    r = 7.0 * ex.scale_factors[k1.octave]  # motion model, th = 7 (monocular)
    med, mn, (mm, _) = timed(lambda: search_by_projection(k1.uv, r, k1.octave - 1, k1.octave + 1, k1.desc, k2,
                                                          query_angle=k1.angle, grid=g), args.repeat)
    rows.append((f"search_by_projection motion model ({len(k1)} pts, r=7*s)", med, mn, f"{(mm >= 0).sum()} matches"))
    r4 = 4.0 * ex.scale_factors[k1.octave]  # local map (radius by view cos ~ 4 px at the predicted level)
    med, mn, (ml, _) = timed(lambda: search_by_projection(k1.uv, r4, k1.octave - 1, k1.octave, k1.desc, k2,
                                                          nn_ratio=0.8, grid=g), args.repeat)
    rows.append((f"search_by_projection local map ({len(k1)} pts, r=4*s)", med, mn, f"{(ml >= 0).sum()} matches"))
    sub = np.arange(0, len(k1), 2)
    med, mn, (mb, _) = timed(lambda: match_by_descriptors(k1.desc[sub], k2.desc, angle_a=k1.angle[sub], angle_b=k2.angle),
                             max(args.repeat // 5, 3))
    rows.append((f"match_by_descriptors ({len(sub)} x {len(k2)})", med, mn, f"{(mb >= 0).sum()} matches"))
    sel = np.flatnonzero(m >= 0)
    F, _ = cv2.findFundamentalMat(k2.uv[m[sel]], k1.uv[sel], cv2.FM_8POINT)  # x1' F x2 = 0 with F12 = F
    e2 = np.linalg.svd(F)[2][-1]
    e2 = e2[:2] / e2[2] if abs(e2[2]) > 1e-12 else np.array([1e9, 1e9])
    half1 = np.arange(len(k1)) % 2 == 0
    half2 = np.arange(len(k2)) % 2 == 0
    med, mn, pairs = timed(lambda: search_for_triangulation_knn(k1, k2, F, e2, ex.level_sigma2, ex.scale_factors, half1,
                                                                 half2, check_orientation=False), max(args.repeat // 5, 3))
    rows.append((f"search_for_triangulation_knn ({half1.sum()} x {half2.sum()} free)", med, mn, f"{len(pairs)} pairs"))
    a = np.repeat(k1.desc, 50, axis=0)
    b = np.repeat(k2.desc[: len(k1)], 50, axis=0)[: len(a)]
    med, mn, _ = timed(lambda: hamming_pairs(a, b), args.repeat)
    rows.append((f"hamming_pairs ({len(a)} pairs)", med, mn, ""))

    print(f"{'what':58s} {'median ms':>10s} {'min ms':>8s}  notes")
    for what, med, mn, note in rows:
        print(f"{what:58s} {med:10.2f} {mn:8.2f}  {note}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
