"""A/B of features/quadtree.py: a git revision's distribute_quadtree against the working tree's on
the FAST corners of KITTI 07 frame 0 (all 8 levels, one call per level), and the working tree's
distribute_quadtree_levels (all levels in one call; the revision's too where it has one), in a new random order every round, outputs
asserted identical, cv2's ORB on frame 0 as the yardstick in the same rounds.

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

from hetslam.bench.accel import CV2_ORB, orb_bench_image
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
    # all levels in one call (the working tree's distribute_quadtree_levels, where it has one)
    level = np.concatenate([np.full(len(a[0]), l) for l, a in enumerate(inputs)])
    batch = (level, *(np.concatenate([a[k] for a in inputs]) for k in range(3)), [a[3:5] for a in inputs], [a[5] for a in inputs])
    starts = np.concatenate(([0], np.cumsum([len(a[0]) for a in inputs])))
    per_level = np.concatenate([old.distribute_quadtree(*a) + starts[l] for l, a in enumerate(inputs)])
    orb = cv2.ORB_create(2000, 1.2, 8)

    def each_level(mod):
        return lambda: [mod.distribute_quadtree(*a) for a in inputs]

    sides = {f"A {args.rev}, per level": each_level(old), "B working tree, per level": each_level(new)}
    if hasattr(new, "distribute_quadtree_levels"):
        assert np.array_equal(new.distribute_quadtree_levels(*batch), per_level)
        sides["C working tree, all levels in one call"] = lambda: new.distribute_quadtree_levels(*batch)
    if hasattr(old, "distribute_quadtree_levels"):
        assert np.array_equal(old.distribute_quadtree_levels(*batch), per_level)
        sides[f"D {args.rev}, all levels in one call"] = lambda: old.distribute_quadtree_levels(*batch)
    sides[CV2_ORB] = lambda: orb.detectAndCompute(img, None)
    t = {k: [] for k in sides}
    rng = np.random.default_rng(0)
    for rnd in range(args.rounds):
        for name in rng.permutation(list(sides)).tolist():  # a new random order every round
            t0 = time.perf_counter()
            sides[name]()
            t[name].append((time.perf_counter() - t0) * 1e3)
    cv2_med = float(np.median(t[CV2_ORB]))
    print(f"{what}: the 8 levels' quadtrees ({sum(len(a[0]) for a in inputs)} corners), {args.rounds} rounds")
    for name, ts in t.items():
        print(f"{name:50s} median {np.median(ts):8.3f} ms  min {np.min(ts):8.3f} ms  ratio to cv2 {np.median(ts) / cv2_med:5.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
