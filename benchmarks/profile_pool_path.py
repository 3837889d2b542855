"""Where a pool job's time goes: CLOCK_MONOTONIC stamps (time.perf_counter_ns, one clock for every
process on a Linux host) in the client and in the worker, joined per job. Prints one table of
median stage times; never a timed test.

    python benchmarks/profile_pool_path.py [--backend opencl] [--op normalize|ransac_hf] [--jobs 100] [--direct]

--direct: the worker and this client are Zenoh peers linked directly (a plain topology's path,
services/topology.py); without it both are clients of the router (a secure topology's path).

The worker runs in a subprocess as a subclass of AccelWorker whose hooks only read the clock (the
job path itself is the shipped code); the client wraps accel_messages.pack_job / unpack_result.
"""

from __future__ import annotations

import argparse
import json
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

clock = time.perf_counter_ns


def worker_main(argv: list[str], out: str) -> int:
    import logging
    import threading

    import hetslam.accel as accel
    from hetslam.services import accel_worker as W

    stamps: dict[str, list] = {"cb": [], "serve": [], "jobs": []}

    class StampedQuery:
        def __init__(self, q, rec):
            self._q, self._rec = q, rec

        def __getattr__(self, name):
            return getattr(self._q, name)

        def reply(self, *a, **k):
            self._rec["reply_start"] = clock()
            self._q.reply(*a, **k)
            self._rec["reply_end"] = clock()

    class StampedWorker(W.AccelWorker):
        def _on_job(self, query):
            t = clock()
            super()._on_job(query)
            stamps["cb"].append((t, clock()))

        def _serve(self, query):
            stamps["serve"].append(clock())
            super()._serve(query)

        def _run(self, query, *args):
            rec = {"run_start": clock()}
            real = accel.run_job

            def timed(*a, **k):
                rec["compute_start"] = clock()
                try:
                    return real(*a, **k)
                finally:
                    rec["compute_end"] = clock()

            accel.run_job = timed  # _run imports run_job from hetslam.accel at each call
            try:
                super()._run(StampedQuery(query, rec), *args)
            finally:
                accel.run_job = real
            stamps["jobs"].append(rec)

    cfg = W.config_from_args(W.build_parser().parse_args(argv))
    w = StampedWorker(cfg, logging.getLogger("profile"))
    w.start()
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    stop.wait()
    w.stop()
    Path(out).write_text(json.dumps(stamps))
    return 0


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--backend", default="opencl")
    p.add_argument("--op", default="normalize", choices=["normalize", "ransac_hf"])
    p.add_argument("--jobs", type=int, default=100)
    p.add_argument("--direct", action="store_true", help="peers linked directly instead of clients of the router")
    p.add_argument("--as-worker", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.as_worker is not None:
        return worker_main(args.as_worker[1:], args.as_worker[0])

    from bench_pool import DIRECT_LISTEN, _free_port, _wait_port

    from hetslam.accel import NormalizeJob, RansacJob, run_job
    from hetslam.accel.scenes import two_view_scene
    from hetslam.transport import accel_messages as am
    from hetslam.services.pool import WorkerPool
    from hetslam.transport.session import open_session

    port = _free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    out = Path(tempfile.mkdtemp(prefix="pool-path-")) / "worker.json"
    py = sys.executable
    quiet = dict(stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    router = subprocess.Popen([py, "-m", "hetslam.services.router", "--listen", endpoint], **quiet)
    _wait_port(port)
    worker = subprocess.Popen([py, __file__, "--as-worker", str(out), "--connect", endpoint, "--worker-id", "prof",
                               "--backends", args.backend, *(["--mode", "peer", "--listen", DIRECT_LISTEN] if args.direct else [])],
                              **quiet)  # fmt: skip
    client: list[dict] = []
    pack, unpack = am.pack_job, am.unpack_result

    def stamped_pack(*a, **k):
        client[-1]["pack_start"] = clock()
        res = pack(*a, **k)
        client[-1]["packed"] = clock()
        return res

    def stamped_unpack(*a, **k):
        client[-1]["recv"] = clock()
        res = unpack(*a, **k)
        client[-1]["unpacked"] = clock()
        return res

    am.pack_job, am.unpack_result = stamped_pack, stamped_unpack
    import hetslam.services.pool as pool_module

    class StampedCheck(pool_module._LazyCheck):
        def check(self, result):
            self.prepare()  # prepared while the worker computes, as the pool does
            client[-1]["check_start"] = clock()
            try:
                return super().check(result)
            finally:
                client[-1]["checked"] = clock()

    pool_module._LazyCheck = StampedCheck
    x1, x2, _ = two_view_scene(2000, outliers=0.2, seed=1)
    job = NormalizeJob(x1, x2) if args.op == "normalize" else RansacJob(x1, x2, iterations=200, sigma=1.0, seed=0)
    local = []
    try:
        session = open_session("peer", [endpoint], [DIRECT_LISTEN]) if args.direct else open_session("client", [endpoint])
        pool = WorkerPool(session, timeout_s=30.0, fallback=False)
        if pool.wait_for_workers(1, 60.0) < 1:
            raise SystemExit("worker did not come up")
        warm = 5
        for _ in range(args.jobs + warm):
            t0 = clock()
            run_job(job, backend=args.backend)
            local.append(clock() - t0)
            client.append({"start": clock()})
            pool.run_job(job)
            client[-1]["end"] = clock()
        pool.close()
        session.close()
    finally:
        worker.send_signal(signal.SIGTERM)
        worker.wait(30)
        router.send_signal(signal.SIGTERM)
        router.wait(15)
    w = json.loads(out.read_text())
    stages = {
        "client: pack the job": lambda c, j, cb, sv: c["packed"] - c["pack_start"],
        "net: client get -> worker callback": lambda c, j, cb, sv: cb[0] - c["packed"],
        "worker: callback (admit, submit)": lambda c, j, cb, sv: cb[1] - cb[0],
        "worker: hand-off to the executor": lambda c, j, cb, sv: sv - cb[1],
        "worker: decode + checks": lambda c, j, cb, sv: j["compute_start"] - sv,
        "worker: run_job (the job)": lambda c, j, cb, sv: j["compute_end"] - j["compute_start"],
        "worker: pack the result": lambda c, j, cb, sv: j["reply_start"] - j["compute_end"],
        "net: worker reply -> client": lambda c, j, cb, sv: c["recv"] - j["reply_start"],
        "client: unpack the result": lambda c, j, cb, sv: c["unpacked"] - c["recv"],
        "client: check the result (on the path)": lambda c, j, cb, sv: c["checked"] - c["check_start"],
        "client: the rest of run_job": lambda c, j, cb, sv: (c["end"] - c["checked"]) + (c["check_start"] - c["unpacked"])
                                                            + (c["pack_start"] - c["start"]),
        "pool.run_job total": lambda c, j, cb, sv: c["end"] - c["start"],
    }
    rows = list(zip(client, w["jobs"], w["cb"], w["serve"]))[warm:]
    print(f"{args.op}, backend {args.backend}, {len(rows)} jobs (each after an in-process run of the same job); medians in us")
    for name, f in stages.items():
        print(f"{name:<38} {statistics.median([f(*r) for r in rows]) / 1e3:9.1f}")
    print(f"{'in-process run_job (client)':<38} {statistics.median(local[warm:]) / 1e3:9.1f}")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    sys.exit(main())
