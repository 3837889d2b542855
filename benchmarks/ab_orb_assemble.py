"""A/B of opencl_orb.assemble_result (the host's last step of an opencl orb_extract job): a git
revision's against the working tree's on the inputs of one real job (KITTI 07 frame 0), in a new
random order every round, results asserted identical, cv2's ORB on the same frame as the yardstick.

    PYTHONPATH=src .venv/bin/python benchmarks/ab_orb_assemble.py REV [--rounds 200]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
import types
from pathlib import Path

import cv2
import numpy as np

from hetslam.accel import OrbJob, run_job
from hetslam.accel import opencl_orb as new
from hetslam.bench.accel import CV2_ORB, orb_bench_image


def module_at(rev: str) -> types.ModuleType:
    root = Path(__file__).resolve().parents[1]
    text = subprocess.run(["git", "show", f"{rev}:src/hetslam/accel/opencl_orb.py"], cwd=root, check=True,
                          capture_output=True, text=True).stdout  # fmt: skip
    mod = types.ModuleType("opencl_orb_at_rev")
    sys.modules[mod.__name__] = mod  # (its dataclasses look their module up)
    exec(compile(text, f"{rev}:opencl_orb.py", "exec"), mod.__dict__)
    return mod


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("rev")
    p.add_argument("--rounds", type=int, default=200)
    args = p.parse_args()
    old = module_at(args.rev)
    img, what = orb_bench_image(None)
    seen = {}
    real = new.assemble_result

    def capture(*a):
        seen["args"] = a
        return real(*a)

    new.assemble_result = capture  # the arguments of one real job
    try:
        run_job(OrbJob(img), backend="opencl")
    finally:
        new.assemble_result = real
    a = seen["args"]
    ra, rb = old.assemble_result(*a), new.assemble_result(*a)
    for f in ("uv", "octave", "angle", "response", "size", "desc"):
        x, y = getattr(ra, f), getattr(rb, f)
        assert x.dtype == y.dtype and np.array_equal(x, y), f
    orb = cv2.ORB_create(2000, 1.2, 8)
    sides = {f"A {args.rev}": lambda: old.assemble_result(*a), "B working tree": lambda: new.assemble_result(*a),
             CV2_ORB: lambda: orb.detectAndCompute(img, None)}  # fmt: skip
    t = {k: [] for k in sides}
    rng = np.random.default_rng(0)
    for _ in range(args.rounds):
        for name in rng.permutation(list(sides)).tolist():
            t0 = time.perf_counter()
            sides[name]()
            t[name].append((time.perf_counter() - t0) * 1e3)
    cv2_med = float(np.median(t[CV2_ORB]))
    print(f"{what}: assemble_result of {len(a[1])} keypoints, {args.rounds} rounds")
    for name, ts in t.items():
        print(f"{name:50s} median {np.median(ts):8.3f} ms  min {np.min(ts):8.3f} ms  ratio to cv2 {np.median(ts) / cv2_med:6.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
