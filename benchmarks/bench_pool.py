"""Accel jobs through the worker pool (client -> router -> one worker, loopback) against the same
job in-process, old code and new code side by side in one run, with a bare Zenoh round trip of the
same payload sizes as the floor. Prints tables; never a timed test.

    python benchmarks/bench_pool.py [--backend opencl] [--old-rev 9380552] [--rounds 5] [--reps 15]

Each code version gets its own router + worker + client driver (subprocesses, PYTHONPATH = that
version's src/; the old one is `git archive` of --old-rev). Rounds alternate the versions and, in
each, the ops; a driver runs every op as pairs (in-process job, pool job) so drift hits both alike.
overhead = median over all pairs of (pool - in-process); p25 = their lower quartile (less hit by
other processes' bursts on a shared machine). The floor: a bare queryable that answers
with as many bytes as the op's result, asked with as many bytes as the op's job, with no compute
("bare") and after computing (a busy loop) as long as the job's in-process median ("bare+wait": the
idle threads of all three processes go to sleep meanwhile, and waking them is part of any remote job). The yardstick,
measured in every round: cv2.ORB_create(2000, 1.2, 8).detectAndCompute on the KITTI frame.
orb_extract (new code only: the old tree has no such job) also runs with Zenoh's shared memory
turned off on all three processes, and the bare round trip of its sizes with the frame written
into an explicit zenoh.shm buffer, to show what shared memory gives a 1226x370 frame.

Links: "old" and "new, routed" are clients of the router (the job crosses the router: how a secure
topology runs); "new" runs as `hetslam up` now runs a plain topology (services/topology.py, "Direct
links"): the worker a Zenoh peer listening on its own loopback port, the driver a peer, linked
directly by Zenoh's gossip through the router. The bare floor is measured both ways. The "check"
column: the median time of the result check on the job's path in that version, timed apart after
each pool job (old: the whole check_result; new: the part left once prepare_check has run).
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEFAULT_FRAME = "/work/shared/datasets/kitti07-000-159/rgb"
SHM_OFF = '{transport: {shared_memory: {enabled: false}}}'
OPS = ("normalize", "ransac_hf", "orb_extract")
DIRECT_LISTEN = "tcp/127.0.0.1:0"  # a direct worker's own listener (services/topology.py)


# -- helpers shared by every process -----------------------------------------------------------------
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_port(port: int, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)
    raise SystemExit(f"router did not listen on {port}")


def _frame_path(arg: str) -> Path:
    p = Path(arg)
    return sorted(p.glob("*.png"))[0] if p.is_dir() else p


def _jobs(frame: Path) -> dict:
    """The benchmark's jobs, built the same way by every code version (old trees lack OrbJob)."""
    import cv2

    import hetslam.accel as accel
    from hetslam.accel.scenes import two_view_scene

    x1, x2, _ = two_view_scene(2000, outliers=0.2, seed=1)
    jobs = {"normalize": accel.NormalizeJob(x1, x2), "ransac_hf": accel.RansacJob(x1, x2, iterations=200, sigma=1.0, seed=0)}
    if hasattr(accel, "OrbJob"):
        jobs["orb_extract"] = accel.OrbJob(cv2.imread(str(frame), cv2.IMREAD_GRAYSCALE))
    return jobs


def _cpu_ms(pid: int) -> float:
    """User + system CPU of a process (all its threads) so far, from /proc (clock ticks)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) * 1e3 / os.sysconf("SC_CLK_TCK")


RUNTIMES = {  # the service runtimes left hetslam.transport (now the wire only) for hetslam.services
    "new": {"router": "hetslam.services.router", "worker": "hetslam.services.accel_worker", "pool": "hetslam.services.pool"},
    "old": {"router": "hetslam.transport.router", "worker": "hetslam.transport.worker", "pool": "hetslam.transport.pool"},
}


def _runtime(src: Path, name: str) -> str:
    """The dotted module of a service runtime in the code version whose package root is src."""
    return RUNTIMES["new" if (src / "hetslam" / "services" / "pool.py").is_file() else "old"][name]


def hetslam_src() -> str:
    """The package root (the folder holding hetslam/) of the code version this process imports."""
    import hetslam

    return str(Path(hetslam.__file__).resolve().parents[1])


def _ms(t0: int) -> float:
    return (time.perf_counter_ns() - t0) / 1e6


# -- driver: one client of one code version, commands on stdin, answers on stdout --------------------
def _check_on_path():
    """-> f(job, result) that runs the version's result check and returns the ms of the part on a
    job's path (None when the version has no checks)."""
    try:
        checks = importlib.import_module("hetslam.accel.result_checks")
    except ImportError:
        return None
    prepare = getattr(checks, "prepare_check", None)

    def timed(job, result) -> float:
        if prepare is None:
            t0 = time.perf_counter_ns()
            checks.check_result(job, result)
            return _ms(t0)
        pc = prepare(job)
        t0 = time.perf_counter_ns()
        pc.check(result)
        return _ms(t0)

    return timed


def driver(endpoint: str, backend: str, frame: Path, mode: str = "client") -> int:
    from hetslam.accel import run_job
    from hetslam.transport.session import open_session

    WorkerPool = importlib.import_module(_runtime(Path(hetslam_src()), "pool")).WorkerPool

    jobs = _jobs(frame)
    check_ms = _check_on_path()
    session = open_session(mode, [endpoint], [DIRECT_LISTEN] if mode == "peer" else [])
    pool = WorkerPool(session, timeout_s=30.0, fallback=False)
    if pool.wait_for_workers(1, 60.0) < 1:
        raise SystemExit("worker did not come up")
    served = set(pool.workers().get("bench", {}))
    local_backend = {op: backend for op in jobs}
    if "orb_extract" in jobs:
        from hetslam.accel import list_devices

        # in-process on the backend the worker runs it on: the first device that serves it
        local_backend["orb_extract"] = next(d.backend for d in list_devices((backend, "numpy")) if "orb_extract" in d.jobs)
    sizes = {}
    if "orb_extract" in jobs:  # only the new code packs; its sizes are the bare floor's
        from hetslam.transport import accel_messages as am

        for op, job in jobs.items():
            res = run_job(job, backend=local_backend[op])
            sizes[op] = (len(am.pack_job(job, "bench-0")[0]), len(am.pack_result(res, "bench-0", "bench", "x", 1.0)[0]))
    print(json.dumps({"ops": sorted(jobs), "sizes": sizes, "devices": sorted(served)}), flush=True)
    for line in sys.stdin:
        cmd = json.loads(line)
        if cmd.get("quit"):
            break
        op, reps = cmd["op"], cmd["reps"]
        job = jobs[op]
        local, remote, checks, cpu_local, cpu_pool = [], [], [], 0, 0
        run_job(job, backend=local_backend[op]), pool.run_job(job)  # warm-up
        for _ in range(reps):
            c0, t0 = time.process_time_ns(), time.perf_counter_ns()
            run_job(job, backend=local_backend[op])
            local.append(_ms(t0))
            c1, t0 = time.process_time_ns(), time.perf_counter_ns()
            result = pool.run_job(job)
            remote.append(_ms(t0))
            cpu_pool += time.process_time_ns() - c1
            cpu_local += c1 - c0
            if check_ms is not None:  # apart, outside the timed pairs
                checks.append(check_ms(job, result))
        print(json.dumps({"local": local, "pool": remote, "check": checks, "cpu_local": cpu_local / 1e6,
                          "cpu_pool": cpu_pool / 1e6}), flush=True)  # fmt: skip
    pool.close()
    session.close()
    return 0


# -- bare Zenoh: a queryable answering N bytes, and its client ----------------------------------------
def bare_server(endpoint: str, direct: bool = False) -> int:
    """Answers hetslam-bench/bare/<reply bytes>/<wait ms> with that many bytes after that wait,
    from a second thread as the worker does; direct: a peer with its own listener, as the worker."""
    import queue
    import threading

    from hetslam.transport.session import open_session

    session = open_session("peer", [endpoint], [DIRECT_LISTEN]) if direct else open_session("client", [endpoint])
    todo: queue.SimpleQueue = queue.SimpleQueue()

    def serve() -> None:
        replies: dict[int, bytes] = {}
        while True:
            query = todo.get()
            _, _, n, wait_ms = str(query.key_expr).split("/")
            if query.payload is not None:
                query.payload.to_bytes()  # as a worker reads its job
            if float(wait_ms) > 0:  # busy, as a computing worker is (a sleep would overshoot by its timer slack)
                end = time.perf_counter() + float(wait_ms) / 1e3
                while time.perf_counter() < end:
                    pass
            reply = replies.get(int(n)) or replies.setdefault(int(n), bytes(int(n)))
            query.reply(query.key_expr, reply)
            query.drop()

    threading.Thread(target=serve, daemon=True).start()
    q = session.declare_queryable("hetslam-bench/bare/*/*", todo.put)
    token = session.liveliness().declare_token("hetslam-bench/bare-up")
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    stop.wait()
    token.undeclare()
    q.undeclare()
    session.close()
    return 0


def bare_client(endpoint: str, mode: str = "client") -> int:
    import zenoh
    from zenoh import shm

    from hetslam.transport.session import open_session

    session = open_session(mode, [endpoint], [DIRECT_LISTEN] if mode == "peer" else [])
    deadline = time.monotonic() + 30
    while not list(session.liveliness().get("hetslam-bench/bare-up", timeout=1.0)):
        if time.monotonic() > deadline:
            raise SystemExit("bare server did not come up")
    provider = None
    none = zenoh.ConsolidationMode.NONE
    print(json.dumps({"ready": True}), flush=True)
    for line in sys.stdin:
        cmd = json.loads(line)
        if cmd.get("quit"):
            break
        req, rep, wait_ms, reps = cmd["req"], cmd["rep"], cmd["wait_ms"], cmd["reps"]
        data, key = bytes(req), f"hetslam-bench/bare/{rep}/{wait_ms:.3f}"
        if cmd.get("explicit_shm") and provider is None:
            provider = shm.ShmProvider.default_backend(64 << 20)
        out = []
        for i in range(reps + 1):
            t0 = time.perf_counter_ns()
            if cmd.get("explicit_shm"):
                buf = provider.alloc(req, shm.BlockOn(shm.GarbageCollect()))
                buf[:] = data  # the API takes bytes: one copy into the segment, as the transport's own
                payload = zenoh.ZBytes(buf)
            else:
                payload = data
            for reply in session.get(key, payload=payload, timeout=10.0, consolidation=none):
                reply.ok.payload.to_bytes()
                break
            if i:  # the first is a warm-up
                out.append(_ms(t0) - wait_ms)
        print(json.dumps({"t": out}), flush=True)
    session.close()
    return 0


# -- orchestration --------------------------------------------------------------------------------------
class Topology:
    """router + worker (+ bare server) + driver of one code version, all subprocesses."""

    def __init__(self, name: str, src: Path, backend: str, frame: Path, zenoh_config: str | None, bare: bool,
                 direct: bool = False):  # fmt: skip
        self.name = name
        self.direct = direct
        peer = ["--mode", "peer", "--listen", DIRECT_LISTEN] if direct else []
        as_peer = ["--peer"] if direct else []
        # one BLAS thread, as every service runs (services/topology.py SERVICE_ENV): BLAS threads of the
        # driver's checks and the worker's jobs would fight the other processes for the 2 cores
        self.env = dict(os.environ, PYTHONPATH=str(src), OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
        if zenoh_config:
            self.env["HETSLAM_ZENOH_CONFIG"] = zenoh_config
        port = _free_port()
        self.endpoint = f"tcp/127.0.0.1:{port}"
        py, me = sys.executable, str(Path(__file__).resolve())
        quiet = dict(stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=self.env)
        self.procs = [subprocess.Popen([py, "-m", _runtime(src, "router"), "--listen", self.endpoint], **quiet)]
        _wait_port(port)
        self.procs.append(subprocess.Popen([py, "-m", _runtime(src, "worker"), "--connect", self.endpoint, "--worker-id", "bench",
                                            "--backends", f"{backend},numpy" if backend != "numpy" else "numpy", *peer], **quiet))  # fmt: skip
        pipes = dict(stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=self.env, text=True)
        self.driver = subprocess.Popen([py, me, "--as", "driver", "--endpoint", self.endpoint, "--backend", backend,
                                        "--frame", str(frame), *as_peer], **pipes)  # fmt: skip
        self.procs.append(self.driver)
        self.bare = None
        if bare:
            self.procs.append(subprocess.Popen([py, me, "--as", "bare-server", "--endpoint", self.endpoint, *as_peer], **quiet))
            self.bare = subprocess.Popen([py, me, "--as", "bare-client", "--endpoint", self.endpoint, *as_peer], **pipes)
            self.procs.append(self.bare)
        self.info = self._read(self.driver)
        if self.bare:
            self._read(self.bare)

    @staticmethod
    def _read(proc) -> dict:
        line = proc.stdout.readline()
        if not line:
            raise SystemExit(f"a benchmark subprocess ended early (exit {proc.poll()})")
        return json.loads(line)

    def ask(self, proc, **cmd) -> dict:
        """One command; the answer has cpu_router / cpu_worker: their CPU ms meanwhile (/proc, 10 ms ticks)."""
        before = [_cpu_ms(p.pid) for p in self.procs[:2]]
        proc.stdin.write(json.dumps(cmd) + "\n")
        proc.stdin.flush()
        out = self._read(proc)
        out["cpu_router"], out["cpu_worker"] = (_cpu_ms(p.pid) - b for p, b in zip(self.procs[:2], before))
        return out

    def close(self) -> None:
        for p in (self.driver, self.bare):
            if p is not None and p.poll() is None:
                p.stdin.write(json.dumps({"quit": True}) + "\n")
                p.stdin.flush()
                p.wait(20)
        for p in reversed(self.procs):
            if p.poll() is None:
                os.kill(p.pid, signal.SIGTERM)
                try:
                    p.wait(15)
                except subprocess.TimeoutExpired:
                    os.kill(p.pid, signal.SIGKILL)
                    p.wait(5)


def export_tree(rev: str, dest: Path) -> Path:
    """`git archive <rev> src` unpacked under dest -> the old src/ directory."""
    archive = dest / "old.tar"
    with open(archive, "wb") as f:
        subprocess.run(["git", "-C", str(REPO), "archive", rev, "src"], stdout=f, check=True)
    with tarfile.open(archive) as t:
        t.extractall(dest, filter="data")
    return dest / "src"


def yardstick_ms(frame: Path, reps: int) -> list[float]:
    import cv2

    img = cv2.imread(str(frame), cv2.IMREAD_GRAYSCALE)
    orb = cv2.ORB_create(2000, 1.2, 8)
    orb.detectAndCompute(img, None)
    out = []
    for _ in range(reps):
        t0 = time.perf_counter_ns()
        orb.detectAndCompute(img, None)
        out.append(_ms(t0))
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--backend", default="opencl", help="backend the worker serves and the in-process run uses")
    p.add_argument("--old-rev", default="9380552", help="git revision of the 'old' code (default: the start of this work)")
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--reps", type=int, default=15, help="pairs per op per round and version")
    p.add_argument("--frame", default=DEFAULT_FRAME, help="KITTI image (or a directory: its first PNG)")
    p.add_argument("--no-shm-off", action="store_true", help="skip the topology with shared memory turned off")
    p.add_argument("--also", action="append", default=[], metavar="NAME=SRC",
                   help="one more code version to compare: a src/ directory (repeatable)")
    p.add_argument("--as", dest="role", default="main", help=argparse.SUPPRESS)
    p.add_argument("--endpoint", help=argparse.SUPPRESS)
    p.add_argument("--peer", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args()
    frame = _frame_path(args.frame)
    mode = "peer" if args.peer else "client"
    if args.role == "driver":
        return driver(args.endpoint, args.backend, frame, mode)
    if args.role == "bare-server":
        return bare_server(args.endpoint, args.peer)
    if args.role == "bare-client":
        return bare_client(args.endpoint, mode)

    load0 = os.getloadavg()[0]
    tmp = Path(tempfile.mkdtemp(prefix="bench-pool-"))
    old_src = export_tree(args.old_rev, tmp)
    shm_off_cfg = tmp / "shm-off.json5"
    shm_off_cfg.write_text(SHM_OFF)
    tops: list[Topology] = []
    try:
        tops.append(Topology("new", REPO / "src", args.backend, frame, None, bare=True, direct=True))
        tops.append(Topology("old", old_src, args.backend, frame, None, bare=False))
        tops.append(Topology("new, routed", REPO / "src", args.backend, frame, None, bare=True))
        if not args.no_shm_off:
            tops.append(Topology("new, SHM off", REPO / "src", args.backend, frame, str(shm_off_cfg), bare=True, direct=True))
        for spec in args.also:
            name, _, src = spec.partition("=")
            tops.append(Topology(name, Path(src), args.backend, frame, None, bare=False))
        new = tops[0]
        sizes = new.info["sizes"]
        samples: dict = {}  # (version, op) -> {"local": [...], "pool": [...]}
        bare: dict = {}  # (label, op) -> [...]
        yard: list[float] = []
        for rnd in range(args.rounds):
            order = tops if rnd % 2 == 0 else tops[::-1]
            for top in order:
                for op in (OPS if rnd % 2 == 0 else OPS[::-1]):
                    if op not in top.info["ops"] or (top.name == "new, SHM off" and op != "orb_extract"):
                        continue
                    got = top.ask(top.driver, op=op, reps=args.reps)
                    d = samples.setdefault((top.name, op), {"local": [], "pool": [], "check": [], "cpu": [0.0, 0.0, 0.0, 0.0, 0]})
                    d["local"] += got["local"]
                    d["pool"] += got["pool"]
                    d["check"] += got.get("check", [])
                    for i, k in enumerate(("cpu_local", "cpu_pool", "cpu_router", "cpu_worker")):
                        d["cpu"][i] += got[k]
                    d["cpu"][4] += args.reps
            for op in OPS:
                req, rep = sizes[op]
                wait = statistics.median(samples[("new", op)]["local"])
                routed = tops[2]
                runs = [("bare direct", new, 0.0, False), ("bare direct+wait", new, wait, False),
                        ("bare routed", routed, 0.0, False), ("bare routed+wait", routed, wait, False)]  # fmt: skip
                if op == "orb_extract":
                    runs.append(("bare direct, expl. SHM", new, 0.0, True))
                    if not args.no_shm_off:
                        runs.append(("bare direct, SHM off", tops[3], 0.0, False))
                for label, top, w, explicit in runs:
                    got = top.ask(top.bare, req=req, rep=rep, wait_ms=w, reps=args.reps, explicit_shm=explicit)
                    bare.setdefault((label, op), []).extend(got["t"])
            yard += yardstick_ms(frame, 10)
    finally:
        for top in tops:
            top.close()

    med = statistics.median

    def p25(v: list[float]) -> float:
        return statistics.quantiles(v, n=4)[0]

    y = med(yard)
    print(f"backend {args.backend}; loopback, pool -> worker direct ('new') or through the router (routed, old); "
          f"{args.rounds} rounds x {args.reps} pairs per op and version, interleaved; medians in ms")  # fmt: skip
    print(f"old = {args.old_rev} (exported tree), new = working tree; yardstick cv2.ORB_create(2000, 1.2, 8)."
          f"detectAndCompute on {frame.name} {y:.3f} ms")  # fmt: skip
    print()
    print(f"load average at the start {load0:.2f}, at the end {os.getloadavg()[0]:.2f} ({os.cpu_count()} cores)")
    print()
    print(f"{'op':<12} {'version':<13} {'in-process':>10} {'pool':>8} {'overhead':>9} {'p25 ovh':>8} {'ovh/yard':>8} "
          f"{'check':>6} {'job B':>7} {'result B':>8}")  # fmt: skip
    for op in OPS:
        for version in ("old", "new, routed", "new", "new, SHM off", *(a.partition("=")[0] for a in args.also)):
            d = samples.get((version, op))
            if d is None:
                continue
            diffs = [r - lo for lo, r in zip(d["local"], d["pool"])]
            ovh = med(diffs)
            req, rep = sizes[op]
            chk = f"{med(d['check']):>6.3f}" if d["check"] else f"{'-':>6}"
            print(f"{op:<12} {version:<13} {med(d['local']):>10.3f} {med(d['pool']):>8.3f} {ovh:>9.3f} {p25(diffs):>8.3f} "
                  f"{ovh / y:>8.3f} {chk} {req:>7d} {rep:>8d}")  # fmt: skip
        old = samples.get(("old", op))
        for version in ("new, routed", "new"):
            new_ = samples.get((version, op))
            if old and new_:
                o = med([r - lo for lo, r in zip(old["local"], old["pool"])])
                n = med([r - lo for lo, r in zip(new_["local"], new_["pool"])])
                print(f"{'':<12} {version}/old: overhead {n / o:.2f}, in-process {med(new_['local']) / med(old['local']):.2f} "
                      f"(in-process is the same job: its ratio is the noise)")  # fmt: skip
    print()
    print("CPU per pool job (ms, all threads of each process; worker includes the job itself; in-process = the driver's "
          "own run of the job, for comparison)")  # fmt: skip
    print(f"{'op':<12} {'version':<13} {'in-process':>10} {'client':>8} {'router':>8} {'worker':>8} {'total-job':>9}")
    for (version, op), d in samples.items():
        loc, cli, rou, wor, n = d["cpu"]
        loc, cli, rou, wor = (v / n for v in (loc, cli, rou, wor))
        print(f"{op:<12} {version:<13} {loc:>10.3f} {cli:>8.3f} {rou:>8.3f} {wor:>8.3f} {cli + rou + wor - loc:>9.3f}")
    print()
    print("bare Zenoh round trip, same sizes (new job/result bytes; direct: peer to peer as 'new', routed: clients of the "
          "router; '+wait': the server waits the op's in-process median first, that wait subtracted)")  # fmt: skip
    print(f"{'op':<12} {'floor':<24} {'round trip':>10} {'p25':>7} {'/yard':>7}")
    for (label, op), t in bare.items():
        print(f"{op:<12} {label:<24} {med(t):>10.3f} {p25(t):>7.3f} {med(t) / y:>7.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
