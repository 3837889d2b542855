"""REST API under load, before and after: 1000 mixed GET requests at 100 concurrent (httpx async).

One store holding a real short run (the KITTI 07 subset's first frames through the services:
router, mapper, tracker, `hetslam feed`; made once, or given with --db) is served by the API of each
source tree (an older commit exported with git archive, and this checkout) as a real uvicorn process
(`python -m hetslam.api`, its tree first on PYTHONPATH), in alternating order per round. Per round and
tree: 100 users (one keep-alive connection each) take the same shuffled mix of requests (runs, trajectory as TUM and JSON, keyframes, map as JSON and
PLY, status, health, metrics), latency per request from send to the body's last byte, errors
(status != 200 or no answer). The table gives per endpoint and tree p50 / p99 / max (ms, medians over
rounds) and the errors (summed). Each round also times cv2.ORB_create(2000, 1.2, 8).detectAndCompute
on the first KITTI frame, the yardstick for the machine's speed in that minute. The load client runs
on the same (2-core) machine as the server: its CPU is part of what is measured.

    PYTHONPATH=$PWD/src .venv/bin/python benchmarks/bench_api_load.py --old 82d389d [--rounds 3]
        [--requests 1000] [--concurrency 100] [--db runs.db] [--frames 40] [--token SECRET]

Goal (issue 15): p99 under 200 ms on this machine, no errors.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_tracking_blocks import DEFAULT, cv2_orb_ms, export_tree  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RUN = "kitti07"
# (label, path and query, weight in the mix)
ENDPOINTS = [
    ("runs", "/runs", 2),
    ("trajectory tum", f"/runs/{RUN}/trajectory", 2),
    ("trajectory json", f"/runs/{RUN}/trajectory?format=json&all_frames=true", 2),
    ("keyframes", f"/runs/{RUN}/keyframes", 1),
    ("map json", f"/runs/{RUN}/map", 2),
    ("map ply", f"/runs/{RUN}/map?format=ply", 1),
    ("status", f"/runs/{RUN}/status", 2),
    ("health", "/health", 1),
    ("metrics", "/metrics", 1),
]


def cpu_model() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return "unknown (no lscpu)"
    fields = dict(line.split(":", 1) for line in out.splitlines() if ":" in line)
    return f"{fields.get('Model name', '?').strip()}, {fields.get('CPU(s)', '?').strip()} CPUs"


def make_store(work: Path, dataset: str, frames: int) -> Path:
    """A store with one real run: `frames` KITTI frames through router, mapper and tracker."""
    from hetslam.services.feed import feed
    from hetslam.services.topology import Topology

    topo = Topology(work / "topology", workers=0, router_port=0, api_port=0)
    topo.workdir.mkdir(parents=True, exist_ok=True)
    try:
        topo.start_router()
        topo.start_mapper()
        topo.start_tracker()
        session = topo.session()
        try:
            topo.wait_ready(120, session)
            s = feed(session, dataset, RUN, rate="max", max_frames=frames)
            print(f"store: {s.sent} frames, outcomes {dict(s.states)}", flush=True)
            time.sleep(1.0)  # the mapper's last updates reach the store
        finally:
            session.close()
    finally:
        topo.stop()
    return topo.db


def start_api(src: Path, db: Path, port: int, log: Path, token: str | None):
    env = dict(os.environ, PYTHONPATH=str(src), OPENBLAS_NUM_THREADS="1")
    env.pop("HETSLAM_API_TOKEN", None)
    if token:
        env["HETSLAM_API_TOKEN"] = token
    proc = subprocess.Popen([sys.executable, "-m", "hetslam.api", "--db", str(db), "--port", str(port), "--log-level", "WARNING"],
                            stdout=open(log, "wb"), stderr=subprocess.STDOUT, env=env)  # fmt: skip
    import httpx

    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"the API of {src} exited with {proc.returncode}: {log.read_text()[-2000:]}")
        try:
            if httpx.get(f"http://127.0.0.1:{port}/health", timeout=1.0).status_code == 200:
                return proc
        except httpx.HTTPError:
            pass
        time.sleep(0.1)
    proc.kill()
    raise RuntimeError(f"the API of {src} did not answer /health in 60 s")


async def load(base: str, plan: list[int], concurrency: int, headers: dict) -> list[tuple[int, float, bool]]:
    """-> (endpoint index, latency ms, ok) per request: `concurrency` users, each with its own
    keep-alive connection (opened by its first request, which includes the TCP connect), taking the
    next request of the plan as soon as its previous one is answered. The clients share one TLS
    context and are made before the clock starts: each building its own loads the CA bundle (~20 ms
    of CPU), which inside the run would stall the event loop and show up as server latency."""
    import httpx

    queue: asyncio.Queue = asyncio.Queue()
    for i in plan:
        queue.put_nowait(i)
    out: list[tuple[int, float, bool]] = []
    import ssl

    tls = ssl.create_default_context()  # one for all (plain http: unused, but each client would load the CA bundle)
    clients = [httpx.AsyncClient(base_url=base, timeout=60.0, headers=headers, verify=tls) for _ in range(concurrency)]

    async def user(client) -> None:
        while True:
            try:
                i = queue.get_nowait()
            except asyncio.QueueEmpty:
                return
            t = time.perf_counter()
            try:
                r = await client.get(ENDPOINTS[i][1])
                ok = r.status_code == 200 and len(r.content) > 0
            except httpx.HTTPError:
                ok = False
            out.append((i, (time.perf_counter() - t) * 1e3, ok))

    try:
        await asyncio.gather(*(user(c) for c in clients))
    finally:
        for c in clients:
            await c.aclose()
    return out


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process so far (/proc/<pid>/stat)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def one_round(src: Path, db: Path, plan: list[int], concurrency: int, work: Path, tag: str, token: str | None):
    """-> (results, server CPU ms per request, client CPU ms per request, wall s)."""
    from hetslam.services.topology import free_port

    port = free_port()
    proc = start_api(src, db, port, work / f"api-{tag}.log", token)
    try:
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        asyncio.run(load(f"http://127.0.0.1:{port}", plan[:50], concurrency, headers))  # warm-up: imports, caches
        s0, c0, w0 = cpu_s(proc.pid), time.process_time(), time.perf_counter()
        res = asyncio.run(load(f"http://127.0.0.1:{port}", plan, concurrency, headers))
        n = len(plan)
        return res, (cpu_s(proc.pid) - s0) * 1e3 / n, (time.process_time() - c0) * 1e3 / n, time.perf_counter() - w0
    finally:
        proc.terminate()
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()


def stats(results: list) -> dict:
    lat = np.array([ms for _, ms, _ in results])
    return {"p50": float(np.percentile(lat, 50)), "p99": float(np.percentile(lat, 99)), "max": float(lat.max()),
            "errors": sum(not ok for _, _, ok in results), "n": len(results)}  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old", help="git commit (or ref) of the old code; omitted: this checkout only")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--requests", type=int, default=1000)
    ap.add_argument("--concurrency", type=int, default=100)
    ap.add_argument("--db", help="an existing store holding run 'kitti07' (default: made from --kitti)")
    ap.add_argument("--kitti", default=str(DEFAULT), help="KITTI subset folder")
    ap.add_argument("--frames", type=int, default=40, help="frames of the run made for the store")
    ap.add_argument("--token", help="also give this checkout's API a bearer token (HETSLAM_API_TOKEN)")
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="bench-api-"))
    db = Path(args.db) if args.db else make_store(work, args.kitti, args.frames)
    trees = {"new": ROOT / "src"}
    if args.old:
        trees = {"old": export_tree(args.old, Path(tempfile.mkdtemp(dir=work))), "new": ROOT / "src"}
    weights = [i for i, (_, _, w) in enumerate(ENDPOINTS) for _ in range(w)]
    rng = random.Random(0)
    plan = [weights[rng.randrange(len(weights))] for _ in range(args.requests)]
    per: dict[str, list[dict]] = {t: [] for t in trees}
    per_ep: dict[str, list[dict]] = {t: [] for t in trees}
    yard = []
    for r in range(args.rounds):
        yard.append(cv2_orb_ms(args.kitti))
        order = list(trees) if r % 2 == 0 else list(reversed(trees))
        for t in order:
            token = args.token if t == "new" else None
            res, server_ms, client_ms, wall = one_round(trees[t], db, plan, args.concurrency, work, f"{t}-{r}", token)
            per[t].append(stats(res) | {"server_cpu_ms": server_ms, "client_cpu_ms": client_ms, "rps": len(res) / wall})
            per_ep[t].append({i: stats([x for x in res if x[0] == i]) for i in range(len(ENDPOINTS)) if any(x[0] == i for x in res)})
            s = per[t][-1]
            print(f"round {r} {t}: p50 {s['p50']:.1f} ms, p99 {s['p99']:.1f} ms, max {s['max']:.1f} ms, errors {s['errors']}, "
                  f"{s['rps']:.0f} requests/s, CPU per request: server {server_ms:.2f} ms, load client {client_ms:.2f} ms",
                  flush=True)  # fmt: skip

    def med(rows: list[dict], key: str) -> float:
        return float(np.median([row[key] for row in rows]))

    print(f"\nCPU: {cpu_model()}; {args.requests} requests, {args.concurrency} concurrent, {args.rounds} rounds "
          f"(medians; errors summed); yardstick cv2 ORB 2000 on KITTI frame 0: median {np.median(yard):.1f} ms "
          f"(rounds {', '.join(f'{y:.1f}' for y in yard)})\n")  # fmt: skip
    cols = list(trees)
    print("| endpoint | " + " | ".join(f"{t} p50 / p99 / max (ms), errors" for t in cols) + " |")
    print("|---|" + "---|" * len(cols))
    for i, (label, path, _) in enumerate(ENDPOINTS):
        cells = []
        for t in cols:
            rows = [row[i] for row in per_ep[t] if i in row]
            cells.append(f"{med(rows, 'p50'):.1f} / {med(rows, 'p99'):.1f} / {med(rows, 'max'):.1f}, {sum(x['errors'] for x in rows)}")
        print(f"| {label} (`{path}`) | " + " | ".join(cells) + " |")
    cells = [f"{med(per[t], 'p50'):.1f} / {med(per[t], 'p99'):.1f} / {med(per[t], 'max'):.1f}, {sum(x['errors'] for x in per[t])}"
             for t in cols]  # fmt: skip
    print("| **all** | " + " | ".join(cells) + " |")
    if "old" in per:
        print(f"\nnew/old: p50 {med(per['new'], 'p50') / med(per['old'], 'p50'):.3f}, "
              f"p99 {med(per['new'], 'p99') / med(per['old'], 'p99'):.3f}, max {med(per['new'], 'max') / med(per['old'], 'max'):.3f}")  # fmt: skip
    print("CPU per request (ms, medians): " + ", ".join(
        f"{t} server {med(per[t], 'server_cpu_ms'):.2f} / load client {med(per[t], 'client_cpu_ms'):.2f}" for t in cols)
        + "; requests/s: " + ", ".join(f"{t} {med(per[t], 'rps'):.0f}" for t in cols))  # fmt: skip
    print("p99 / yardstick: " + ", ".join(f"{t} {med(per[t], 'p99') / np.median(yard):.1f}" for t in cols))
    print(f"(old = {args.old or '-'}, new = working tree{', with a bearer token' if args.token else ''}; store {db})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
