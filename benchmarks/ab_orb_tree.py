"""The whole opencl orb_extract of an old tree (`git archive REV`, every module of it, imported in a
child process of its own) against this working tree's, with cv2's ORB at its default threads and at
one thread (as the tracker runs it), interleaved in a new random order every round; the old tree's
and this tree's results are checked identical to this tree's numpy reference before timing.

    PYTHONPATH=src .venv/bin/python benchmarks/ab_orb_tree.py [REV] [--rounds 60] [--image FILE] [--numpy]

The child times its own call (perf_counter around run_job, as the parent does for its rows) and
answers over a pipe; while it runs the parent waits on the pipe, and the other way round, so no
two targets run at once. Each process has its own PoCL context (its own idle worker threads).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from hetslam.accel import OrbJob, run_job
from hetslam.accel.jobs import validate_orb
from hetslam.accel.opencl_backend import get_runner
from hetslam.accel.opencl_orb import OrbPipeline
from hetslam.accel.opencl_runtime import cl, has_fp64
from hetslam.bench.accel import CV2_ORB, orb_bench_image

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ab_orb_extract_rev import print_ratio_table  # noqa: E402
from bench_orb_extract import one_thread  # noqa: E402  cv2 at one thread, as the tracker runs it

ROOT = Path(__file__).resolve().parents[1]
FIELDS = ("uv", "octave", "angle", "response", "size", "desc")

# the child: the old tree's hetslam on its path; one job per "run" line, its ms back
CHILD = r"""
import sys, time
import numpy as np
from hetslam.accel import OrbJob, run_job
img = np.load(sys.argv[1])
job = OrbJob(img)
r = run_job(job, backend="opencl")
np.savez(sys.argv[2], **{f: getattr(r, f) for f in %r})
run_job(job, backend="opencl")
print("ready", flush=True)
for line in sys.stdin:
    t0 = time.perf_counter()
    run_job(job, backend="opencl")
    print(f"{(time.perf_counter() - t0) * 1e3:.6f}", flush=True)
""" % (FIELDS,)


def cpu_model() -> str:
    out = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
    return next((l.split(":", 1)[1].strip() for l in out.splitlines() if l.startswith("Model name")), "?")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("rev", nargs="?", default="087fcff")
    p.add_argument("--rounds", type=int, default=60)
    p.add_argument("--image", default=None)
    p.add_argument("--numpy", action="store_true", help="also time the numpy reference (slow)")
    args = p.parse_args()
    load_before = os.getloadavg()[0]
    img, what = orb_bench_image(args.image)
    job = OrbJob(img)
    ref = run_job(job, backend="numpy")
    with tempfile.TemporaryDirectory() as tmp:
        tree = Path(tmp) / "tree"
        tree.mkdir()
        archive = subprocess.run(["git", "archive", args.rev, "src"], cwd=ROOT, check=True, capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(tree)], input=archive, check=True)
        np.save(Path(tmp) / "img.npy", img)
        env = dict(os.environ, PYTHONPATH=str(tree / "src"))
        child = subprocess.Popen([sys.executable, "-c", CHILD, str(Path(tmp) / "img.npy"), str(Path(tmp) / "old.npz")],
                                 stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                                 env=env, cwd=tmp)  # fmt: skip
        try:
            assert child.stdout.readline().strip() == "ready", "the old tree's child did not start"
            old = np.load(Path(tmp) / "old.npz")
            for f in FIELDS:
                assert np.array_equal(old[f], getattr(ref, f)), f"{args.rev}: {f} differs from the reference"

            def old_job() -> float:
                child.stdin.write("run\n")
                child.stdin.flush()
                return float(child.stdout.readline())

            r = get_runner()
            inputs = validate_orb(job)
            kw = dict(zero_copy=r.zero_copy, fp64=has_fp64(r.device), name=r.caps.name)
            host_qt = OrbPipeline(cl, r.ctx, r.queue, r.device, device_quadtree=False, **kw)
            orb = cv2.ORB_create(2000, 1.2, 8)

            def timed(fn):
                def run() -> float:
                    t0 = time.perf_counter()
                    fn()
                    return (time.perf_counter() - t0) * 1e3
                return run

            def on_host_qt():
                with r.lock:
                    return host_qt.run(inputs, "opencl")

            cv2_1t = "  the same, cv2.setNumThreads(1)"
            sides = {f"opencl at {args.rev} (its own process)": old_job,
                     "opencl, working tree": timed(lambda: run_job(job, backend="opencl")),
                     "  working tree, host quadtree": timed(on_host_qt),
                     CV2_ORB: timed(lambda: orb.detectAndCompute(img, None)),
                     cv2_1t: timed(lambda: one_thread(lambda: orb.detectAndCompute(img, None)))}  # fmt: skip
            if args.numpy:
                sides["numpy reference"] = timed(lambda: run_job(job, backend="numpy"))
            for name, got in (("opencl, working tree", run_job(job, backend="opencl")), ("host quadtree", on_host_qt())):
                for f in FIELDS:
                    assert np.array_equal(getattr(got, f), getattr(ref, f)), (name, f)
            for fn in sides.values():
                fn()
            t = {k: [] for k in sides}
            rng = np.random.default_rng(0)
            for _ in range(args.rounds):
                for name in rng.permutation(list(sides)).tolist():
                    t[name].append(sides[name]())
        finally:
            child.stdin.close()
            child.wait(timeout=30)
    load_after = os.getloadavg()[0]
    c, c1 = float(np.median(t[CV2_ORB])), float(np.median(t[cv2_1t]))
    print(f"load average {load_before:.1f} before, {load_after:.1f} after; cpu: {cpu_model()}; opencl device {r.caps.name}")
    print(f"{what}, {img.shape[1]}x{img.shape[0]}; {args.rounds} rounds, random order; results identical to the reference")
    print_ratio_table(t, c, c1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
