"""Job round trip through the worker pool (router + one worker process on loopback) against the
same job in-process. Prints a table; never a timed test.

    python benchmarks/bench_pool.py [--matches 2000] [--iterations 200] [--repeats 30] [--backend numpy]
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import statistics
import subprocess
import sys
import time

import numpy as np

from hetslam.accel import NormalizeJob, RansacJob, run_job
from hetslam.accel.scenes import two_view_scene
from hetslam.transport import accel_messages as am
from hetslam.transport import codec
from hetslam.services.pool import WorkerPool
from hetslam.transport.session import open_session


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_port(port: int, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)
    raise SystemExit(f"router did not listen on {port}")


def _ms(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return (time.perf_counter() - t0) * 1e3


def _interleaved(fa, fb, repeats: int) -> tuple[list[float], list[float]]:
    """Alternate a and b so a busy shared machine's drift hits both alike."""
    fa(), fb()  # warm-up (the first message goes over TCP while the shared-memory pool is made)
    a, b = [], []
    for _ in range(repeats):
        a.append(_ms(fa))
        b.append(_ms(fb))
    return a, b


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--matches", type=int, default=2000)
    p.add_argument("--iterations", type=int, default=200)
    p.add_argument("--repeats", type=int, default=30)
    p.add_argument("--backend", default="numpy", help="backend the worker serves and the in-process run uses")
    args = p.parse_args()

    x1, x2, _ = two_view_scene(args.matches, outliers=0.2, seed=1)
    jobs = {
        f"ransac_hf {args.matches} matches x {args.iterations} it": RansacJob(x1, x2, iterations=args.iterations, sigma=1.0, seed=0),
        f"normalize 2 x {args.matches} points": NormalizeJob(x1, x2),
    }
    port = _free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    py = sys.executable
    quiet = dict(stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    router = subprocess.Popen([py, "-m", "hetslam.services.router", "--listen", endpoint], **quiet)
    worker = None
    try:
        _wait_port(port)
        worker = subprocess.Popen([py, "-m", "hetslam.services.accel_worker", "--connect", endpoint, "--worker-id", "bench",
                                   "--backends", args.backend], **quiet)  # fmt: skip
        session = open_session("client", [endpoint])
        pool = WorkerPool(session, timeout_s=30.0, fallback=False)
        if pool.wait_for_workers(1, 60.0) < 1:
            raise SystemExit("worker did not come up")
        rows = []
        for name, job in jobs.items():
            local, remote = _interleaved(lambda: run_job(job, backend=args.backend), lambda: pool.run_job(job), args.repeats)
            enc = [_ms(lambda: codec.encode(am.job_to_proto(job))) for _ in range(args.repeats)]
            size = len(codec.encode(am.job_to_proto(job))[0])
            med_l, med_r = statistics.median(local), statistics.median(remote)
            overhead = statistics.median([r - l for l, r in zip(local, remote)])
            rows.append((name, med_l, med_r, overhead, min(local), min(remote), statistics.median(enc), size))
        worker_ms = pool.stats()["workers"]["bench"]["mean_ms"]
        pool.close()
        session.close()
    finally:
        for proc in (worker, router):
            if proc is not None and proc.poll() is None:
                os.kill(proc.pid, signal.SIGTERM)
                proc.wait(15)
    print(f"backend {args.backend}, {args.repeats} repeats, medians; worker + router on loopback (client -> router -> worker)")
    print(f"{'job':<34} {'in-process':>11} {'pool':>9} {'overhead':>9} {'min in-proc':>12} {'min pool':>9} {'encode':>7} {'job bytes':>10}")
    for name, l, r, o, ml, mr, e, s in rows:
        print(f"{name:<34} {l:>11.3f} {r:>9.3f} {o:>9.3f} {ml:>12.3f} {mr:>9.3f} {e:>7.3f} {s:>10d}")
    print("(ms; overhead = median of per-pair differences pool - in-process)")
    print(f"(pool mean round trip over all jobs: {worker_ms:.3f} ms)")
    return 0


if __name__ == "__main__":
    np.seterr(all="ignore")
    sys.exit(main())
