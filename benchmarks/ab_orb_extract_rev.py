"""The whole opencl orb_extract of a git revision (its opencl_orb.py host code and its kernels)
against the working tree's, with the numpy reference and cv2's ORB at its default threads and at
one thread (as the tracker runs it), in a new random order every round, results asserted identical.

    PYTHONPATH=src .venv/bin/python benchmarks/ab_orb_extract_rev.py REV [--rounds 100] [--image FILE]

The revision's opencl_orb.py runs from its text with this tree's other modules (features/quadtree.py
included: its distribute_quadtree gives the same result as any earlier one, tests/unit/
test_features_quadtree.py).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
import types
from pathlib import Path

import cv2
import numpy as np

from hetslam.accel import OrbJob, run_job
from hetslam.bench.accel import CV2_ORB, orb_bench_image
from hetslam.accel.jobs import validate_orb
from hetslam.accel.opencl_backend import get_runner
from hetslam.accel.opencl_orb import OrbPipeline
from hetslam.accel.opencl_runtime import cl, has_fp64

ROOT = Path(__file__).resolve().parents[1]


def git_show(rev: str, path: str) -> str:
    return subprocess.run(["git", "show", f"{rev}:{path}"], cwd=ROOT, check=True, capture_output=True, text=True).stdout


def pipeline_at(rev: str):
    """The revision's OrbPipeline class, and its kernel texts."""
    mod = types.ModuleType("opencl_orb_at_rev")
    sys.modules[mod.__name__] = mod  # (its dataclasses look their module up)
    exec(compile(git_show(rev, "src/hetslam/accel/opencl_orb.py"), f"{rev}:opencl_orb.py", "exec"), mod.__dict__)
    texts = {n: git_show(rev, f"src/hetslam/accel/kernels/{n}") for n in ("orb.cl", "orb_math.cl")}
    return mod.OrbPipeline, texts


def print_ratio_table(t: dict, c: float, c1: float) -> None:
    """Each target's median and min ms, and its median over cv2's (c) and cv2 at one thread's (c1)."""
    print(f"{'target':50s} {'median ms':>10s} {'min ms':>8s} {'/ cv2':>7s} {'/ cv2 1 thread':>15s}")
    for name, ts in t.items():
        m = float(np.median(ts))
        print(f"{name:50s} {m:10.3f} {np.min(ts):8.3f} {m / c:7.2f} {m / c1:15.2f}")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("rev")
    p.add_argument("--rounds", type=int, default=100)
    p.add_argument("--image", default=None)
    args = p.parse_args()
    load_before = os.getloadavg()[0]
    img, what = orb_bench_image(args.image)
    job = OrbJob(img)
    inputs = validate_orb(job)
    r = get_runner()
    old_cls, texts = pipeline_at(args.rev)
    kw = dict(zero_copy=r.zero_copy, fp64=has_fp64(r.device), name=r.caps.name)
    old = old_cls(cl, r.ctx, r.queue, r.device, texts=texts, **kw)
    new = OrbPipeline(cl, r.ctx, r.queue, r.device, **kw)
    orb = cv2.ORB_create(2000, 1.2, 8)

    def one_thread(fn):
        n = cv2.getNumThreads()
        cv2.setNumThreads(1)
        try:
            return fn()
        finally:
            cv2.setNumThreads(n)

    def on(pipe):
        def run():
            with r.lock:
                return pipe.run(inputs, "opencl")
        return run

    cv2_1t = "  the same, cv2.setNumThreads(1)"
    sides = {"numpy reference": lambda: run_job(job, backend="numpy"), f"opencl at {args.rev}": on(old),
             "opencl, working tree": on(new), CV2_ORB: lambda: orb.detectAndCompute(img, None),
             cv2_1t: lambda: one_thread(lambda: orb.detectAndCompute(img, None))}  # fmt: skip
    ref = sides["numpy reference"]()
    for name in (f"opencl at {args.rev}", "opencl, working tree"):
        got = sides[name]()
        sides[name]()
        for f in ("uv", "octave", "angle", "response", "size", "desc"):
            assert np.array_equal(getattr(ref, f), getattr(got, f)), (name, f)
    t = {k: [] for k in sides}
    rng = np.random.default_rng(0)
    for _ in range(args.rounds):
        for name in rng.permutation(list(sides)).tolist():
            t0 = time.perf_counter()
            sides[name]()
            t[name].append((time.perf_counter() - t0) * 1e3)
    load_after = os.getloadavg()[0]
    c, c1 = float(np.median(t[CV2_ORB])), float(np.median(t[cv2_1t]))
    print(f"load average {load_before:.1f} before, {load_after:.1f} after; {what}, {img.shape[1]}x{img.shape[0]}; "
          f"{args.rounds} rounds, random order; opencl device {r.caps.name}")  # fmt: skip
    print_ratio_table(t, c, c1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
