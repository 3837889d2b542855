"""A/B of features/quadtree.py: a git revision's distribute_quadtree against the working tree's on
the FAST corners of KITTI 07 frames (all 8 levels), alternating with the order swapped every round,
outputs asserted identical, cv2's ORB on frame 0 as the yardstick in the same rounds.

    PYTHONPATH=src .venv/bin/python benchmarks/ab_quadtree.py REV [--rounds 60]
"""

from __future__ import annotations

import argparse
import subprocess
import time
import types
from pathlib import Path

import cv2
import numpy as np

from hetslam.accel.bench import CV2_ORB, orb_bench_image
from hetslam.features import ORBExtractor
from hetslam.features import quadtree as new


def module_at(rev: str) -> types.ModuleType:
    root = Path(__file__).resolve().parents[1]
    text = subprocess.run(["git", "show", f"{rev}:src/hetslam/features/quadtree.py"], cwd=root, check=True,
                          capture_output=True, text=True).stdout  # fmt: skip
    mod = types.ModuleType("quadtree_at_rev")
    exec(compile(text, f"{rev}:quadtree.py", "exec"), mod.__dict__)
    return mod


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("rev")
    p.add_argument("--rounds", type=int, default=60)
    args = p.parse_args()
    old = module_at(args.rev)
    img, what = orb_bench_image(None)
    ex = ORBExtractor(2000, 1.2, 8, 20, 7)
    inputs = []
    for level, image in enumerate(ex.pyramid(img)):
        x, y, r, (w, h) = ex._fast.detect(image)
        inputs.append((x, y, r, w, h, int(ex.features_per_level[level])))
    for a in inputs:
        assert np.array_equal(old.distribute_quadtree(*a), new.distribute_quadtree(*a))
    orb = cv2.ORB_create(2000, 1.2, 8)
    sides = {f"A {args.rev}": old.distribute_quadtree, "B working tree": new.distribute_quadtree}
    t = {k: [] for k in [*sides, CV2_ORB]}
    for rnd in range(args.rounds):
        for name in list(sides)[:: 1 if rnd % 2 == 0 else -1]:
            t0 = time.perf_counter()
            for a in inputs:
                sides[name](*a)
            t[name].append((time.perf_counter() - t0) * 1e3)
        t0 = time.perf_counter()
        orb.detectAndCompute(img, None)
        t[CV2_ORB].append((time.perf_counter() - t0) * 1e3)
    cv2_med = float(np.median(t[CV2_ORB]))
    print(f"{what}: the 8 levels' quadtrees ({sum(len(a[0]) for a in inputs)} corners), {args.rounds} rounds")
    for name, ts in t.items():
        print(f"{name:50s} median {np.median(ts):8.3f} ms  min {np.min(ts):8.3f} ms  ratio to cv2 {np.median(ts) / cv2_med:5.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
