"""What checking a worker's answer costs the client (accel/result_checks.py), beside the jobs.

    PYTHONPATH=$PWD/src python benchmarks/bench_result_checks.py [--rounds 15]

Per round, interleaved: a ransac_hf job (the bench scene: 2000 matches, 20 % outliers, 200
iterations) on the numpy reference and on the default OpenCL device where there is one, the check of
its result; an orb_extract job of KITTI 07 frame 0 (numpy) and its check; and the yardstick,
cv2.ORB_create(2000, 1.2, 8).detectAndCompute on the same frame. Medians in ms; each row's ratio to
the yardstick. The check is added work (there is no "before" to compare): the table says what it
adds to a job served remotely.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

KITTI = Path("/work/shared/datasets/kitti07-000-159")


def _ms(f) -> float:
    t = time.perf_counter()
    f()
    return (time.perf_counter() - t) * 1e3


def main() -> None:
    import cv2

    from hetslam.accel import OrbJob, RansacJob, run_job
    from hetslam.accel.result_checks import check_result
    from hetslam.accel.scenes import two_view_scene

    p = argparse.ArgumentParser()
    p.add_argument("--rounds", type=int, default=15)
    args = p.parse_args()
    x1, x2, _ = two_view_scene(2000, outliers=0.2, seed=1)
    rjob = RansacJob(x1, x2, iterations=200, sigma=1.0, seed=1)
    img = cv2.imread(str(sorted((KITTI / "rgb").glob("*.png"))[0]), cv2.IMREAD_GRAYSCALE)
    ojob = OrbJob(img)
    orb = cv2.ORB_create(2000, 1.2, 8)
    try:
        run_job(rjob, backend="opencl")
        has_cl = True
    except Exception as exc:  # no usable OpenCL device here: that row is left out
        print(f"(no opencl row: {exc})")
        has_cl = False
    rres, ores = run_job(rjob), run_job(ojob)
    check_result(rjob, rres)
    check_result(ojob, ores)
    rows: dict[str, list[float]] = {}
    for _ in range(args.rounds):
        steps = [("yardstick cv2 ORB detectAndCompute", lambda: orb.detectAndCompute(img, None)),
                 ("ransac_hf job, numpy", lambda: run_job(rjob)),
                 ("ransac_hf result check", lambda: check_result(rjob, rres)),
                 ("orb_extract job, numpy", lambda: run_job(ojob)),
                 ("orb_extract result check", lambda: check_result(ojob, ores))]  # fmt: skip
        if has_cl:
            steps.insert(2, ("ransac_hf job, opencl", lambda: run_job(rjob, backend="opencl")))
        for name, f in steps:
            rows.setdefault(name, []).append(_ms(f))
    yard = float(np.median(rows["yardstick cv2 ORB detectAndCompute"]))
    print(f"{'what':40s} {'median ms':>10s} {'x yardstick':>12s}")
    for name, v in rows.items():
        m = float(np.median(v))
        print(f"{name:40s} {m:10.3f} {m / yard:12.3f}")


if __name__ == "__main__":
    main()
