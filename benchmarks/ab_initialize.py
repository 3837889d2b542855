"""A/B of map initialization and of the hypotheses lane widths, old tree against this one, in one run.

    git archive <old-commit> src | tar -x -C /tmp/old
    OCL_ICD_VENDORS=/etc/OpenCL/vendors/pocl.icd PYTHONPATH=$PWD/src python benchmarks/ab_initialize.py --old-src /tmp/old/src

Per round, in alternating order, each tree runs in its own subprocess (PYTHONPATH = that tree):
`hetslam bench accel --repeats R --json` (its initialize and ransac_hf rows), and initialize() on the
inputs of every call the tracker makes while initializing on KITTI 07 (recorded once, with this tree,
at the start). Each round also times the yardstick, cv2.ORB_create(2000, 1.2, 8).detectAndCompute on
KITTI 07 frame 0. Then, in this process: the old and the new reconstruct_f / reconstruct_h side by
side (the old module loaded from its file), and one runner per hypotheses lane width on the default
OpenCL device, ransac_hf jobs (the bench scene) interleaved across the widths. Medians throughout.
(OCL_ICD_VENDORS as above leaves out the pip-bundled PoCL device that cannot build kernels here.)
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

KITTI = Path("/work/shared/datasets/kitti07-000-159")
HERE_SRC = Path(__file__).resolve().parents[1] / "src"
VENV_HETSLAM = Path(sys.executable).with_name("hetslam")

RECORD = r"""
import pickle, sys
import hetslam.tracking.tracker as trk
from hetslam.io.datasets import open_dataset
from hetslam.io.settings import find_settings, load_settings
from hetslam.system.slam import tracker_config
calls, real = [], trk.initialize
def recording(x1, x2, K, **kw):
    calls.append((x1.copy(), x2.copy(), K.copy(), kw))
    return real(x1, x2, K, **kw)
trk.initialize = recording
ds = open_dataset(sys.argv[1])
settings = load_settings(find_settings("KITTI04-12")).with_image_size(*ds.image_size)
t = trk.Tracker(settings.camera, tracker_config(settings), lambda m: None)
for fr in ds:
    t.track(fr.index, fr.timestamp, fr.image)
    if t.state.name == "OK":
        break
pickle.dump(calls, open(sys.argv[2], "wb"))
"""

TIME_KITTI = r"""
import json, pickle, sys, time
import numpy as np
from hetslam.initializer import initialize
calls = pickle.load(open(sys.argv[1], "rb"))
reps = int(sys.argv[2])
per = []
for backend in ("numpy", "opencl"):  # the tracker's call (its default backend, numpy), then on opencl
    for x1, x2, K, kw in calls:
        initialize(x1, x2, K, **kw, backend=backend)
        ts = []
        for _ in range(reps):
            t0 = time.perf_counter(); initialize(x1, x2, K, **kw, backend=backend); ts.append((time.perf_counter() - t0) * 1e3)
        per.append(float(np.median(ts)))
print(json.dumps(per))
"""


def env_for(src: Path) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(src)
    env.setdefault("HETSLAM_SETTINGS_DIR", str(HERE_SRC.parent / "settings"))
    return env


def yardstick_ms(reps: int = 20) -> float:
    import cv2

    img = cv2.imread(str(sorted((KITTI / "rgb").glob("*.png"))[0]), cv2.IMREAD_GRAYSCALE)
    orb = cv2.ORB_create(2000, 1.2, 8)
    orb.detectAndCompute(img, None)
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        orb.detectAndCompute(img, None)
        ts.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(ts))


def bench_rows(src: Path, repeats: int) -> dict:
    out = subprocess.run([str(VENV_HETSLAM), "bench", "accel", "--repeats", str(repeats), "--json"], env=env_for(src),
                         capture_output=True, text=True, check=True).stdout
    data = json.loads(out.strip().splitlines()[-1])
    return {(r["job"], r["target"]): r["median_ms"] for r in data["rows"] if "median_ms" in r}


def kitti_ms(src: Path, calls: Path, reps: int) -> list[float]:
    out = subprocess.run([sys.executable, "-c", TIME_KITTI, str(calls), str(reps)], env=env_for(src),
                         capture_output=True, text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def lanes_ab(rounds: int, jobs_per_round: int) -> None:
    from hetslam.accel import RansacJob, opencl_backend
    from hetslam.accel.opencl_runtime import DeviceRunner, lane_candidates
    from hetslam.accel.scenes import two_view_scene

    t0 = time.perf_counter()
    base = opencl_backend.get_runner()
    setup = time.perf_counter() - t0
    widths = lane_candidates(base.device)
    print(f"\nhypotheses lanes on {base.caps.name}: chosen {base.hyp_lanes}; runner set-up {setup:.2f} s, of which "
          f"the lane choice {base.lane_choice.setup_s if base.lane_choice else 0:.2f} s")
    runners = {w: base if w == base.hyp_lanes else DeviceRunner(base.device, base.caps, hyp_lanes=w) for w in widths}
    x1, x2, _ = two_view_scene(2000, planar=0.0, outliers=0.2, noise_px=1.0, seed=0)
    job = RansacJob(x1, x2, iterations=200, sigma=1.0, seed=0)
    host = {w: [] for w in widths}
    hyp = {w: [] for w in widths}
    yard = []
    for _ in range(rounds):
        yard.append(yardstick_ms(10))
        for w, r in runners.items():
            r.ransac(job)
            for _ in range(jobs_per_round):
                t1 = time.perf_counter()
                r.ransac(job)
                host[w].append((time.perf_counter() - t1) * 1e3)
                hyp[w].append(r.last_kernel_ms["hypotheses"])
    y = float(np.median(yard))
    print(f"ransac_hf (bench scene, 2000 matches, 200 iterations), {rounds} rounds x {jobs_per_round} jobs per width, "
          f"yardstick ORB {y:.2f} ms")
    print("| lanes | ransac_hf median ms | p90 ms | hypotheses kernel median ms | job / yardstick |")
    print("| --- | --- | --- | --- | --- |")
    for w in widths:
        m = float(np.median(host[w]))
        print(f"| {w}{' (chosen)' if w == base.hyp_lanes else ''} | {m:.3f} | {np.percentile(host[w], 90):.3f} | "
              f"{np.median(hyp[w]):.3f} | {m / y:.4f} |")


def reconstruction_ab(old_src: Path, rounds: int, reps: int) -> None:
    """reconstruct_f / reconstruct_h of the old tree's geometry/reconstruction.py (loaded from its file
    under another name: what it imports, triangulate and the E decomposition, is unchanged) against
    this tree's, in this process, interleaved, on the bench scene's RANSAC models and inliers."""
    import importlib.util

    from hetslam.accel import RansacJob, run_job
    from hetslam.accel.scenes import K_TUM1, two_view_scene
    from hetslam.geometry import reconstruction as new

    spec = importlib.util.spec_from_file_location("old_reconstruction", old_src / "hetslam/geometry/reconstruction.py")
    old = sys.modules["old_reconstruction"] = importlib.util.module_from_spec(spec)  # dataclasses look it up
    spec.loader.exec_module(old)
    x1, x2, _ = two_view_scene(2000, planar=0.0, outliers=0.2, noise_px=1.0, seed=0)
    r = run_job(RansacJob(x1, x2, iterations=200, sigma=1.0, seed=0), backend="numpy")
    cases = {"reconstruct_f (4 motions x %d inliers)" % r.inliers_f.sum(): ("reconstruct_f", r.F21, r.inliers_f),
             "reconstruct_h (8 motions x %d inliers)" % r.inliers_h.sum(): ("reconstruct_h", r.H21, r.inliers_h)}
    times = {(c, m): [] for c in cases for m in ("old", "new")}
    yard = []
    for rnd in range(rounds):
        yard.append(yardstick_ms(5))
        for c, (fn, model, inl) in cases.items():
            for m in (("old", "new") if rnd % 2 == 0 else ("new", "old")):
                f = getattr(old if m == "old" else new, fn)
                for _ in range(reps):
                    t0 = time.perf_counter()
                    f(model, inl, x1, x2, K_TUM1)
                    times[(c, m)].append((time.perf_counter() - t0) * 1e3)
    y = float(np.median(yard))
    print(f"\nreconstruction alone (bench scene, numpy RANSAC's models), in one process, {rounds} rounds x {reps}, "
          f"interleaved; yardstick ORB {y:.2f} ms")
    print("| step | old ms | new ms | new / old | new / yardstick |")
    print("| --- | --- | --- | --- | --- |")
    for c in cases:
        o, n = float(np.median(times[(c, "old")])), float(np.median(times[(c, "new")]))
        print(f"| {c} | {o:.3f} | {n:.3f} | {n / o:.3f} | {n / y:.4f} |")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--old-src", required=True, type=Path)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--repeats", type=int, default=100, help="hetslam bench accel --repeats")
    p.add_argument("--kitti-reps", type=int, default=15)
    p.add_argument("--lane-rounds", type=int, default=10)
    p.add_argument("--lane-jobs", type=int, default=30)
    a = p.parse_args()
    trees = {"old": a.old_src.resolve(), "new": HERE_SRC}
    tmp = Path(tempfile.mkdtemp(prefix="ab_init_"))
    calls = tmp / "kitti_calls.pkl"
    subprocess.run([sys.executable, "-c", RECORD, str(KITTI), str(calls)], env=env_for(HERE_SRC), check=True)
    n_calls = len(pickle.load(open(calls, "rb")))
    bench: dict[str, list[dict]] = {"old": [], "new": []}
    kitti: dict[str, list[list[float]]] = {"old": [], "new": []}
    yard = []
    for rnd in range(a.rounds):
        order = ("old", "new") if rnd % 2 == 0 else ("new", "old")
        yard.append(yardstick_ms())
        for tree in order:
            bench[tree].append(bench_rows(trees[tree], a.repeats))
            kitti[tree].append(kitti_ms(trees[tree], calls, a.kitti_reps))
        yard.append(yardstick_ms())
        print(f"round {rnd + 1}/{a.rounds} done", file=sys.stderr)
    y = float(np.median(yard))
    print(f"old: {trees['old']}\nnew: {trees['new']}\n{a.rounds} rounds, order alternating; yardstick "
          f"cv2 ORB(2000, 1.2, 8).detectAndCompute on KITTI 07 frame 0: median {y:.2f} ms "
          f"(range {min(yard):.2f}-{max(yard):.2f})")
    print("\n`hetslam bench accel --repeats %d` rows (median over rounds of each run's median):" % a.repeats)
    print("| job | target | old ms | new ms | new / old | old / yardstick | new / yardstick |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for key in bench["new"][0]:
        if key[0] not in ("initialize", "ransac_hf") or key not in bench["old"][0]:
            continue
        o = float(np.median([b[key] for b in bench["old"]]))
        n = float(np.median([b[key] for b in bench["new"]]))
        print(f"| {key[0]} | {key[1][:48]} | {o:.3f} | {n:.3f} | {n / o:.3f} | {o / y:.3f} | {n / y:.3f} |")
    print(f"\nthe tracker's {n_calls} initialize() calls on KITTI 07 (its inputs and settings), median ms per call:")
    print("| call | backend | old ms | new ms | new / old |")
    print("| --- | --- | --- | --- | --- |")
    for i in range(2 * n_calls):
        o = float(np.median([k[i] for k in kitti["old"]]))
        n = float(np.median([k[i] for k in kitti["new"]]))
        backend = "numpy (the tracker's)" if i < n_calls else "opencl"
        print(f"| {i % n_calls} | {backend} | {o:.3f} | {n:.3f} | {n / o:.3f} |")
    reconstruction_ab(trees["old"], a.rounds * 2, 10)
    lanes_ab(a.lane_rounds, a.lane_jobs)
    return 0


if __name__ == "__main__":
    sys.exit(main())
