"""`hetslam bench accel`: every accel job on every device found, side by side, in one run.

Host-observed times are wall-clock around run_job (validation, transfers, launches, result
assembly); kernel times are the sum of OpenCL profiling events (CUDA events) where a backend has
them. The map-initialization row runs hetslam.initializer on each backend, and the orb_extract rows
take a simulator frame where the KITTI subset is absent, so this module sits above both layers.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from hetslam.accel.backends import list_devices, run_job
from hetslam.accel.errors import AccelJobError
from hetslam.accel.jobs import NormalizeJob, OrbJob, RansacJob
from hetslam.accel.scenes import K_TUM1, two_view_scene

ORBSLAM2_MS = {"ransac_hf": 11.5, "initialize": 31.0}  # ORB-SLAM2 C++ here (docs/accelerators.md): FindHomography 6.0 + FindFundamental 5.5; Initialize()
PAPER_TABLE3 = {"Laptop CPU (i5-4300U)": 0.133, "Laptop GPU (920MX)": 0.073, "TX1 CPU": 0.365, "TX1 GPU": 0.384}
PAPER_TABLE4 = {"DE1-SoC FPGA": 0.160, "TX1 GPU": 0.220, "Laptop GPU (920MX)": 0.026}


def _time(fn, repeats: int, warmup: int = 3):
    for _ in range(warmup):
        fn()
    host, kern = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        r = fn()
        host.append((time.perf_counter() - t0) * 1e3)
        k = getattr(r, "kernel_ms", None)
        if k is not None:
            kern.append(k)
    return {
        "median_ms": float(np.median(host)),
        "p90_ms": float(np.percentile(host, 90)),
        "kernel_median_ms": float(np.median(kern)) if kern else None,
    }


def _targets():
    """(label, backend, device) of every device found, with the FPGA variant on its PoCL emulator."""
    from hetslam.accel import fpga_backend

    if not fpga_backend.devices():
        fpga_backend.configure(emulate=True)
    return [(f"{d.backend}:{d.name}", d.backend, d.name, d) for d in list_devices()]


def _cv2_ransac(x1, x2, iterations):
    import cv2

    def run():
        cv2.findHomography(x1, x2, cv2.RANSAC, 5.991**0.5, maxIters=iterations)
        cv2.findFundamentalMat(x1, x2, cv2.FM_RANSAC, 3.841**0.5, 0.99, iterations)

    return run


KITTI_FRAME = Path("datasets") / "kitti07-000-159" / "rgb" / "000000.png"
CV2_ORB = "cv2.ORB_create(2000, 1.2, 8).detectAndCompute"


def orb_bench_image(path: str | None = None) -> tuple[np.ndarray, str]:
    """(gray image, what it is): the given file, else KITTI 07 frame 0 from ../shared (beside the
    checkout or the working directory), else frame 0 of the simulator's nonplanar scenario."""
    import cv2

    if path is not None:
        img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise AccelJobError(f"orb bench image {path} cannot be read")
        return img, str(path)
    for shared in (Path(__file__).resolve().parents[3].parent / "shared", Path.cwd().parent / "shared"):
        f = shared / KITTI_FRAME
        if f.is_file():
            return cv2.imread(str(f), cv2.IMREAD_GRAYSCALE), f"KITTI 07 frame 0 ({f})"
    from hetslam.sim import CAMERA, build_scene, scenario_poses
    from hetslam.sim.render import Renderer, finish_image

    pose = scenario_poses("nonplanar", 16)[0]
    image, _ = Renderer(build_scene("nonplanar", seed=0), CAMERA.K, CAMERA.width, CAMERA.height).render(np.linalg.inv(pose))
    return finish_image(image, np.random.default_rng(0)), "simulator frame (nonplanar scenario, frame 0; no KITTI in ../shared)"


def orb_rows(img: np.ndarray, targets, repeats: int) -> list[dict]:
    """orb_extract on every device that serves it and cv2's ORB on the same image, interleaved
    (one call of each per round in a random order, `repeats` rounds, medians), each with its ratio
    to cv2's."""
    import cv2

    job = OrbJob(img)
    orb = cv2.ORB_create(2000, 1.2, 8)
    runs = [(label, (lambda b=backend, d=dev: run_job(job, backend=b, device=d)))
            for label, backend, dev, caps in targets if "orb_extract" in caps.jobs]  # fmt: skip
    runs.append((CV2_ORB, lambda: orb.detectAndCompute(img, None)))
    host = {label: [] for label, _ in runs}
    kern = {label: [] for label, _ in runs}
    errors = {}
    for label, fn in runs:  # warm-up: program builds, caches
        try:
            for _ in range(2):
                fn()
        except AccelJobError as exc:
            errors[label] = str(exc)
    rng = np.random.default_rng(0)
    for _ in range(repeats):
        # a new random order every round: a job right after one of the same runtime (PoCL's or
        # cv2's threads) finds its worker threads awake, so no row may follow a like one more often
        for i in rng.permutation(len(runs)).tolist():
            label, fn = runs[i]
            if label in errors:
                continue
            t0 = time.perf_counter()
            r = fn()
            host[label].append((time.perf_counter() - t0) * 1e3)
            k = getattr(r, "kernel_ms", None)
            if k is not None:
                kern[label].append(k)
    cv2_med = float(np.median(host[CV2_ORB]))
    rows = []
    for label, _ in runs:
        if label in errors:
            rows.append({"job": "orb_extract", "target": label, "error": errors[label]})
            continue
        med = float(np.median(host[label]))
        rows.append({"job": "orb_extract" if label != CV2_ORB else "orb (cv2)", "target": label, "median_ms": med,
                     "p90_ms": float(np.percentile(host[label], 90)),
                     "kernel_median_ms": float(np.median(kern[label])) if kern[label] else None,
                     "ratio_to_cv2": med / cv2_med})  # fmt: skip
    return rows


def run_benchmarks(repeats: int = 30, as_json: bool = False, matches: int = 2000, orb_image: str | None = None) -> int:
    x1, x2, _ = two_view_scene(matches, planar=0.0, outliers=0.2, noise_px=1.0, seed=0)
    job = RansacJob(x1, x2, iterations=200, sigma=1.0, seed=0)
    rows = []
    targets = _targets()
    for label, backend, dev, caps in targets:
        if "ransac_hf" not in caps.jobs:
            continue
        try:
            t = _time(lambda: run_job(job, backend=backend, device=dev), repeats)
        except AccelJobError as exc:
            rows.append({"job": "ransac_hf", "target": label, "error": str(exc)})
            continue
        rows.append({"job": "ransac_hf", "target": label, **t, "orbslam2_ms": ORBSLAM2_MS["ransac_hf"]})
    rows.append({"job": "ransac_hf", "target": "cv2.findHomography+findFundamentalMat (RANSAC, 200 it)",
                 **_time(_cv2_ransac(x1.astype(np.float32), x2.astype(np.float32), 200), repeats),
                 "orbslam2_ms": ORBSLAM2_MS["ransac_hf"]})  # fmt: skip
    try:
        from hetslam.initializer import initialize
    except ImportError:
        initialize = None
    if initialize is not None:
        for label, backend, dev, caps in targets:
            if "ransac_hf" not in caps.jobs:
                continue
            t = _time(lambda: initialize(x1, x2, K_TUM1, backend=backend, device=dev), max(5, repeats // 3), warmup=1)
            rows.append({"job": "initialize", "target": label, **t, "orbslam2_ms": ORBSLAM2_MS["initialize"]})
    rng = np.random.default_rng(1)
    two = NormalizeJob(rng.uniform(0, 640, (2048, 2)), rng.uniform(0, 480, (2048, 2)))
    one = NormalizeJob(rng.uniform(0, 640, (1024, 2)), None)
    for name, njob in (("normalize 2x2048", two), ("normalize 1x1024", one)):
        for label, backend, dev, caps in targets:
            t = _time(lambda: run_job(njob, backend=backend, device=dev), repeats)
            rows.append({"job": name, "target": label, **t})
    from hetslam.accel.opencl_runtime import lane_choices

    lanes = {name: {"lanes": c.lanes, "kernel_ms": c.kernel_ms, "setup_s": c.setup_s} for name, c in lane_choices().items()}
    img, what = orb_bench_image(orb_image)
    rows.extend(orb_rows(img, targets, repeats))
    if as_json:
        json.dump({"matches": matches, "iterations": 200, "orb_image": what, "rows": rows, "hypothesis_lanes": lanes},
                  sys.stdout)
        sys.stdout.write("\n")
        return 0
    print(f"ransac_hf scene: {matches} matches, 20 % outliers, 1 px noise, 200 iterations, both models")
    print(f"orb_extract image: {what}, {img.shape[1]}x{img.shape[0]}, 2000 features, 8 levels, 1.2; "
          f"interleaved with {CV2_ORB} ({repeats} rounds, random order); ratio = median / cv2's median")
    print(f"{'job':18s} {'target':62s} {'median ms':>10s} {'p90 ms':>8s} {'kernel ms':>10s} {'ORB-SLAM2 ms':>13s} {'ratio':>6s}")
    for r in rows:
        if "error" in r:
            print(f"{r['job']:18s} {r['target'][:62]:62s} error: {r['error']}")
            continue
        k = "-" if r.get("kernel_median_ms") is None else f"{r['kernel_median_ms']:.3f}"
        o = "-" if r.get("orbslam2_ms") is None else f"{r['orbslam2_ms']:.1f}"
        q = "" if r.get("ratio_to_cv2") is None else f"{r['ratio_to_cv2']:6.2f}"
        print(f"{r['job']:18s} {r['target'][:62]:62s} {r['median_ms']:10.3f} {r['p90_ms']:8.3f} {k:>10s} {o:>13s} {q:>6s}")
    for name, c in lanes.items():
        per = ", ".join(f"{w}: {t:.3f}" for w, t in c["kernel_ms"].items())
        print(f"hypotheses lanes on {name}: {c['lanes']} (chosen at set-up in {c['setup_s']:.2f} s; "
              f"hypotheses kernel median ms per width {per})")
    print("\nPaper Table 3 (Normalize, 2 frames x 2048 keypoints, ms):", ", ".join(f"{k} {v}" for k, v in PAPER_TABLE3.items()))
    print("Paper Table 4 (Normalize, 1 frame x 1024 keypoints, ms):", ", ".join(f"{k} {v}" for k, v in PAPER_TABLE4.items()))
    return 0
