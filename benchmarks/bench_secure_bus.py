"""What roles on the bus cost: the same local topology (router, 1 numpy worker, mapper, tracker)
plain (TCP, no access control) and secure (`hetslam up --secure`: mutual TLS, per-role access
control, the router reading Zenoh's interceptor log to count refusals), in alternating rounds in
one run, and secure without the refusal counting (secure-nocount: `count_refusals: false`). Prints
a table; never a timed test.

    python benchmarks/bench_secure_bus.py [--rounds 3] [--frames 20] [--jobs 20] [--queries 40]

Per round and mode, from this process as a client of the topology: a health query to the tracker
(a small query/reply through the router), ransac_hf jobs through the WorkerPool (1000 matches,
request ~50 KB), and --frames KITTI frames fed at rate max (each frame waits for its pose; the
tracker's and mapper's work dominates). The yardstick, measured in every round:
cv2.ORB_create(2000, 1.2, 8).detectAndCompute on the first KITTI frame.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))
KITTI = Path("/work/shared/datasets/kitti07-000-159")


def yardstick_ms(reps: int = 5) -> float:
    import cv2

    img = cv2.imread(str(sorted((KITTI / "rgb").glob("*.png"))[0]), cv2.IMREAD_GRAYSCALE)
    orb = cv2.ORB_create(2000, 1.2, 8)
    out = []
    for _ in range(reps):
        t0 = time.perf_counter()
        orb.detectAndCompute(img, None)
        out.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(out)


def one_round(mode: str, frames: int, jobs: int, queries: int) -> dict:
    import os

    secure = mode != "plain"
    # secure-nocount: the same access control, without the router reading Zenoh's interceptor log
    os.environ["HETSLAM_ROUTER_COUNT_REFUSALS"] = "false" if mode == "secure-nocount" else "true"
    from hetslam.accel import RansacJob
    from hetslam.accel.scenes import two_view_scene
    from hetslam.services.feed import feed
    from hetslam.services.health import query_health
    from hetslam.services.pool import WorkerPool
    from hetslam.services.topology import Topology
    from hetslam.transport.session import open_session

    with tempfile.TemporaryDirectory(prefix="bench-secure-") as tmp:
        topo = Topology(tmp, workers=1, router_port=0, api_port=0, secure=secure, mapper_args=("--no-loop-closing",))
        topo.start_router()
        topo.start_worker(0)
        topo.start_mapper()
        topo.start_tracker()
        try:
            session = topo.session() if secure else open_session("client", [topo.endpoint])
            feeder = open_session("client", [topo.endpoint], role="feeder", secrets=topo.secrets)
            asker = open_session("client", [topo.endpoint], role="tracker", secrets=topo.secrets)  # may ask jobs
            try:
                topo.wait_ready(60, session)
                q = []
                for _ in range(queries):
                    t0 = time.perf_counter()
                    assert query_health(session, "tracker", timeout_s=2.0)
                    q.append((time.perf_counter() - t0) * 1e3)
                j = []
                with WorkerPool(asker, timeout_s=30.0, fallback=False) as pool:
                    pool.wait_for_workers(1, timeout_s=15.0)
                    for i in range(jobs + 2):  # the first two warm the worker up
                        x1, x2, _ = two_view_scene(1000, planar=0.3, outliers=0.2, noise_px=1.0, seed=i)
                        t0 = time.perf_counter()
                        pool.run_job(RansacJob(x1, x2, iterations=200, sigma=1.0, seed=i))
                        if i >= 2:
                            j.append((time.perf_counter() - t0) * 1e3)
                t0 = time.perf_counter()
                s = feed(feeder, str(KITTI), "bench", rate="max", max_frames=frames)
                fps = len(s.outcomes) / (time.perf_counter() - t0)
            finally:
                for x in (session, feeder, asker):
                    x.close()
        finally:
            topo.stop()
    return {"health_ms": statistics.median(q), "job_ms": statistics.median(j), "feed_fps": fps}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--frames", type=int, default=20)
    p.add_argument("--jobs", type=int, default=20)
    p.add_argument("--queries", type=int, default=40)
    args = p.parse_args()
    modes = ("plain", "secure", "secure-nocount")
    results = {m: [] for m in modes}
    yard = []
    for r in range(args.rounds):
        order = modes[r % 3:] + modes[:r % 3]
        for mode in order:
            results[mode].append(one_round(mode, args.frames, args.jobs, args.queries))
            yard.append(yardstick_ms())
            print(f"round {r + 1} {mode:6s}: " + ", ".join(f"{k} {v:.2f}" for k, v in results[mode][-1].items()), flush=True)
    ym = statistics.median(yard)
    print(f"\nmedians over {args.rounds} rounds (yardstick cv2 ORB 2000 on a KITTI frame: {ym:.1f} ms, median of {len(yard)})")
    print(f"{'measure':34s} {'plain':>9s} {'secure':>9s} {'nocount':>9s} {'secure/plain':>13s} {'nocount/plain':>14s} {'plain/yard':>11s}")
    for key, label in (("health_ms", "health query round trip (ms)"), ("job_ms", "ransac_hf job via pool (ms)"),
                       ("feed_fps", "KITTI feed, rate max (frames/s)")):  # fmt: skip
        a = statistics.median(x[key] for x in results["plain"])
        b = statistics.median(x[key] for x in results["secure"])
        c = statistics.median(x[key] for x in results["secure-nocount"])
        ya = a / ym if key != "feed_fps" else float("nan")
        print(f"{label:34s} {a:9.2f} {b:9.2f} {c:9.2f} {b / a:13.2f} {c / a:14.2f} {ya:11.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
