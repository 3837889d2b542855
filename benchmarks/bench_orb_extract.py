"""orb_extract per backend beside cv2's ORB on one image, interleaved rounds, as a table.

    PYTHONPATH=src .venv/bin/python benchmarks/bench_orb_extract.py [--rounds 30] [--image FILE] [--device NAME]

One round runs each target once, in a new random order every round (numpy reference, opencl on
its first device or --device, the
same device with the choices named by --flip flipped (host_blur, wide, batch_quadtree,
early_level0, device_quadtree, flush, gather; with "--flip batch_quadtree early_level0" the row is the host path before both),
cv2.ORB_create(2000, 1.2, 8).detectAndCompute with cv2's default threads and with one thread as
the tracker runs it, and with --cv2-one-thread-opencl the opencl job with cv2 at one thread);
medians over the rounds, and each target's median as a ratio to cv2's in the same run, both
thread settings. The opencl rows also split the job: the device time
of each kernel (profiling events) and the host's wall time by phase (the kernels run inside
"enqueue", "wait for corners" and "describe + read"). The machine is shared
and noisy: compare rows of one run, not runs.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import time

import cv2
import numpy as np

from hetslam.accel import OrbJob, run_job
from hetslam.bench.accel import CV2_ORB, orb_bench_image
from hetslam.accel.jobs import validate_orb
from hetslam.accel.opencl_backend import get_runner
from hetslam.accel.opencl_orb import OrbPipeline
from hetslam.accel.opencl_runtime import cl, has_fp64


def cpu_model() -> str:
    """lscpu's model name (the table's machine)."""
    out = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
    return next((l.split(":", 1)[1].strip() for l in out.splitlines() if l.startswith("Model name")), "?")


CV2_1T = "  the same, cv2.setNumThreads(1) (as the tracker runs it)"
OCL_1T = "  opencl job, cv2.setNumThreads(1)"


def one_thread(fn):
    """fn() with cv2 at one thread (TrackerConfig.opencv_threads), the previous count restored."""
    n = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        return fn()
    finally:
        cv2.setNumThreads(n)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rounds", type=int, default=30)
    p.add_argument("--image", default=None)
    p.add_argument("--device", default=None)
    p.add_argument("--n-features", type=int, default=2000)
    p.add_argument("--flip", nargs="+", choices=["host_blur", "wide", "batch_quadtree", "early_level0", "device_quadtree", "flush", "gather"], default=["host_blur"],
                   help="the OrbPipeline choices the extra opencl row flips against the default")
    p.add_argument("--cv2-one-thread-opencl", action="store_true",
                   help="also the opencl job with cv2 at one thread (its host cv2 calls: pyramid, smoothing)")
    args = p.parse_args()
    load_before = os.getloadavg()[0]
    img, what = orb_bench_image(args.image)
    job = OrbJob(img, n_features=args.n_features)
    runner = get_runner(args.device)
    orb = cv2.ORB_create(2000, 1.2, 8)
    # the same device with some of OrbPipeline's choices flipped against their defaults (--flip)
    default = OrbPipeline(cl, runner.ctx, runner.queue, runner.device, zero_copy=runner.zero_copy,
                          fp64=has_fp64(runner.device), name=runner.caps.name)  # fmt: skip
    flipped = {"host_blur": not default.host_blur, "wide": not default.wide, "batch_quadtree": not default.batch_quadtree,
               "early_level0": not default.early_level0, "device_quadtree": not default.device_quadtree,
               "flush": not default.flush, "gather": not default.gather}
    flipped_pipe = OrbPipeline(cl, runner.ctx, runner.queue, runner.device, zero_copy=runner.zero_copy,
                           fp64=has_fp64(runner.device), name=runner.caps.name,
                           **{f: flipped[f] for f in args.flip})  # fmt: skip
    flip_label = "  same device, " + ", ".join(f"{f} = {getattr(flipped_pipe, f)}" for f in args.flip)
    inputs = validate_orb(job)

    def with_flipped():
        with runner.lock:
            return flipped_pipe.run(inputs, "opencl")

    targets = {
        "numpy reference": lambda: run_job(job, backend="numpy"),
        f"opencl:{runner.caps.name}": lambda: run_job(job, backend="opencl", device=runner.caps.name),
        flip_label: with_flipped,
        CV2_ORB: lambda: orb.detectAndCompute(img, None),
        CV2_1T: lambda: one_thread(lambda: orb.detectAndCompute(img, None)),
    }
    if args.cv2_one_thread_opencl:
        targets[OCL_1T] = lambda: one_thread(lambda: run_job(job, backend="opencl", device=runner.caps.name))
    for fn in targets.values():
        fn()
        fn()
    times = {k: [] for k in targets}
    split: dict[str, list[float]] = {}
    names = list(targets)
    rng = np.random.default_rng(0)
    for rnd in range(args.rounds):
        # a new random order every round: a job right after another of the same runtime finds its
        # worker threads awake (PoCL's, cv2's), several ms here, so with a fixed or rotating order
        # the rows that follow a like one more often win; shuffled, every row has every predecessor
        # equally often
        for name in rng.permutation(names).tolist():
            fn = targets[name]
            t0 = time.perf_counter()
            r = fn()
            dt = (time.perf_counter() - t0) * 1e3
            times[name].append(dt)
            if name.startswith("opencl:"):  # (the phases of the default opencl row only)
                for k, v in runner._orb.last_kernel_ms.items():
                    split.setdefault(f"kernel {k}", []).append(v)
                for k, v in runner._orb.last_host_ms.items():
                    split.setdefault(f"host {k}", []).append(v)
    load_after = os.getloadavg()[0]
    cv2_med = float(np.median(times[CV2_ORB]))
    print(f"load average {load_before:.1f} before, {load_after:.1f} after; cpu: {cpu_model()}")
    print(f"image: {what}, {img.shape[1]}x{img.shape[0]}; {args.n_features} features, 8 levels, 1.2; {args.rounds} interleaved rounds")
    cv2_1t_med = float(np.median(times[CV2_1T]))
    print(f"{'target':58s} {'median ms':>10s} {'min ms':>8s} {'ratio to cv2':>13s} {'to cv2 1 thread':>16s}")
    for name, ts in times.items():
        print(f"{name:58s} {np.median(ts):10.3f} {np.min(ts):8.3f} {np.median(ts) / cv2_med:13.2f} {np.median(ts) / cv2_1t_med:16.2f}")
    for k, v in split.items():
        print(f"{'  opencl ' + k:58s} {np.median(v):10.3f} {np.min(v):8.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
