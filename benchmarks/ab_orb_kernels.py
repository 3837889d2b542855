"""A/B of the orb_extract OpenCL kernels: a git revision's kernels/orb*.cl against the working
tree's, in one process, on the same device and image, with cv2's ORB as the yardstick, the three
in a new random order every round.

    PYTHONPATH=src .venv/bin/python benchmarks/ab_orb_kernels.py REV [--rounds 40] [--image FILE]

Both sides share the host code of the working tree; results are checked identical every round.
"""

from __future__ import annotations

import argparse
import subprocess
import time
from pathlib import Path

import cv2
import numpy as np

from hetslam.bench.accel import CV2_ORB, orb_bench_image
from hetslam.accel.jobs import OrbJob, validate_orb
from hetslam.accel.opencl_backend import get_runner
from hetslam.accel.opencl_orb import OrbPipeline
from hetslam.accel.opencl_runtime import cl, has_fp64

KERNELS = "src/hetslam/accel/kernels"


def git_texts(rev: str) -> dict[str, str]:
    root = Path(__file__).resolve().parents[1]
    out = {}
    for name in ("orb.cl", "orb_math.cl", "orb_quadtree.cl"):
        r = subprocess.run(["git", "show", f"{rev}:{KERNELS}/{name}"], cwd=root, capture_output=True, text=True)
        if r.returncode == 0:
            out[name] = r.stdout
    if "orb.cl" not in out:
        raise SystemExit(f"{rev} has no {KERNELS}/orb.cl")
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("rev")
    p.add_argument("--rounds", type=int, default=40)
    p.add_argument("--image", default=None)
    args = p.parse_args()
    img, what = orb_bench_image(args.image)
    inputs = validate_orb(OrbJob(img))
    r = get_runner()
    def make(texts):
        # a revision without the wide fast_scores kernel runs the uchar16 one
        wide = None if texts is None or "WIDE_SCORES" in texts["orb.cl"] else False
        # both sides with the same host path: level 0 queued early where the revision's fast_weak
        # takes its cell from the global id (launches with an offset)
        early = texts is None or "get_global_id(0) / CELL_WG" in texts["orb.cl"]
        # the quadtree on the device on both sides where the revision has orb_quadtree.cl
        dev_qt = None if texts is None else "orb_quadtree.cl" in texts
        return OrbPipeline(cl, r.ctx, r.queue, r.device, zero_copy=r.zero_copy, fp64=has_fp64(r.device),
                           name=r.caps.name, texts=texts, wide=wide, early_level0=early, device_quadtree=dev_qt)  # fmt: skip

    sides = {f"A {args.rev}": make(git_texts(args.rev)), "B working tree": make(None)}
    orb = cv2.ORB_create(2000, 1.2, 8)
    wall = {k: [] for k in [*sides, CV2_ORB]}
    kern: dict[str, dict[str, list[float]]] = {k: {} for k in sides}
    rng = np.random.default_rng(0)
    for rnd in range(args.rounds + 2):
        outs = {}
        # a random order of A, B and cv2 every round: a job right after one of the same runtime
        # finds its threads awake, so every side must have every predecessor equally often
        order = rng.permutation([*sides, CV2_ORB]).tolist()
        for name in order:
            if name == CV2_ORB:
                t0 = time.perf_counter()
                orb.detectAndCompute(img, None)
                if rnd >= 2:
                    wall[CV2_ORB].append((time.perf_counter() - t0) * 1e3)
                continue
            pipe = sides[name]
            t0 = time.perf_counter()
            with r.lock:
                res = pipe.run(inputs, "opencl")
            dt = (time.perf_counter() - t0) * 1e3
            outs[name] = res
            if rnd >= 2:
                wall[name].append(dt)
                for k, v in pipe.last_kernel_ms.items():
                    kern[name].setdefault(k, []).append(v)
        a, b = outs.values()
        assert np.array_equal(a.uv, b.uv) and np.array_equal(a.desc, b.desc) and np.array_equal(a.angle, b.angle)
    cv2_med = float(np.median(wall[CV2_ORB]))
    print(f"image: {what}; {args.rounds} rounds, A, B and cv2 in a random order each round, identical results every round")
    print(f"{'':40s} {'median ms':>10s} {'min ms':>8s} {'ratio to cv2':>13s}")
    for name, ts in wall.items():
        print(f"{name:40s} {np.median(ts):10.3f} {np.min(ts):8.3f} {np.median(ts) / cv2_med:13.2f}")
    for k in kern["B working tree"]:
        va, vb = kern[f"A {args.rev}"].get(k, [np.nan]), kern["B working tree"][k]
        print(f"  kernel {k:31s} A {np.median(va):8.3f}  B {np.median(vb):8.3f}  (min A {np.min(va):.3f}, B {np.min(vb):.3f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
