"""Checks the system test (docker/system-test.sh) runs against a compose deployment.

Each subcommand asserts one thing and exits non-zero with a message saying what was wrong. They
talk to the deployment the way a user would: REST on the published API port, Zenoh through the
published router port. Only the standard library and hetslam are needed, so `store-put` also
runs inside a service container (its source is piped to `python -` there).

    python tests/system/checks.py workers --api http://127.0.0.1:18000 --expect 2
    python tests/system/checks.py jobs --api URL --router tcp/127.0.0.1:17447 --jobs 12 [--served-by ID ...]
        [--stop-after K --stop-cmd "docker kill C"]   # a worker dies mid-run: no job may be lost
    python - store-put --db /data/hetslam-runs.db --run NAME --frames 50 < tests/system/checks.py
    python tests/system/checks.py store-get --api URL --run NAME --frames 50
    python tests/system/checks.py trajectory --api URL --run NAME --dataset DIR --reference out/run/trajectory.tum
    python tests/system/checks.py snapshot --api URL --out FILE          # jobs served per worker, now
    python tests/system/checks.py served-since --api URL --snapshot FILE [--ids ID ...]
    python tests/system/checks.py wait-frames --api URL --run NAME --frames 2
    HETSLAM_SECRETS=DIR python tests/system/checks.py forged --api URL --router tls/127.0.0.1:17447 --run NAME
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import time
import urllib.error
import urllib.request


class CheckFailed(Exception):
    """An assertion of the system test did not hold."""


def get_bytes(url: str, timeout_s: float = 5.0) -> bytes:
    """GET with the bearer token of a secure deployment's API (HETSLAM_API_TOKEN), if one is set."""
    import os

    token = os.environ.get("HETSLAM_API_TOKEN", "")
    request = urllib.request.Request(url, headers={"Authorization": f"Bearer {token}"} if token else {})
    try:
        with urllib.request.urlopen(request, timeout=timeout_s) as r:
            return r.read()
    except urllib.error.HTTPError as exc:
        raise CheckFailed(f"GET {url}: HTTP {exc.code}: {exc.read()[:300]!r}") from None
    except (urllib.error.URLError, OSError) as exc:
        raise CheckFailed(f"GET {url}: {exc}") from None


def get_json(url: str, timeout_s: float = 5.0):
    return json.loads(get_bytes(url, timeout_s))


def serving_workers(api: str) -> dict[str, dict]:
    return {w["worker_id"]: w for w in get_json(f"{api}/workers") if w.get("status") == "serving"}


def wait_workers(api: str, expect: int, timeout_s: float) -> dict[str, dict]:
    """Poll GET /workers until exactly `expect` workers are serving."""
    deadline = time.monotonic() + timeout_s
    seen: dict[str, dict] = {}
    while time.monotonic() < deadline:
        try:
            seen = serving_workers(api)
        except CheckFailed:
            seen = {}
        if len(seen) == expect:
            return seen
        time.sleep(0.5)
    raise CheckFailed(f"GET /workers: {len(seen)} serving workers after {timeout_s:.0f} s, expected {expect}: {sorted(seen)}")


def cmd_workers(args) -> int:
    seen = wait_workers(args.api, args.expect, args.timeout)
    for wid, w in sorted(seen.items()):
        devs = ", ".join(f"{d['backend']}:{d['slug']}" for d in w["devices"])
        print(f"worker {wid}: {w['status']}, devices {devs}, jobs served {w['jobs_served']}")
    return 0


def cmd_jobs(args) -> int:
    """Send RANSAC jobs through the router with hetslam's worker pool (no local fallback), check
    each result against the in-process numpy reference, and that every given worker served some.
    With --stop-cmd, that command (e.g. `docker kill` of one worker) runs while job --stop-after is
    in flight, the rest after it; every job must still come back right (the pool retries)."""
    import numpy as np

    from hetslam.accel import RansacJob, run_job
    from hetslam.accel.scenes import two_view_scene
    from hetslam.services.pool import WorkerPool
    from hetslam.transport.session import open_session

    before = {wid: w["jobs_served"] for wid, w in serving_workers(args.api).items()}
    expected = set(args.served_by or before)
    missing = expected - set(before)
    if missing:
        raise CheckFailed(f"workers {sorted(missing)} are not serving (serving: {sorted(before)})")
    session = open_session("client", [args.router])
    try:
        with WorkerPool(session, timeout_s=30.0, fallback=False) as pool:
            if pool.wait_for_workers(len(before), timeout_s=15.0) < len(before):
                raise CheckFailed(f"the pool sees {sorted(pool.workers())}, GET /workers {sorted(before)}")
            t0 = time.perf_counter()
            stopper = None
            for i in range(args.jobs):
                x1, x2, _ = two_view_scene(1000, planar=0.3, outliers=0.2, noise_px=1.0, seed=i)
                job = RansacJob(x1, x2, iterations=200, sigma=1.0, seed=i)
                if args.stop_cmd and i == args.stop_after:
                    stopper = subprocess.Popen(shlex.split(args.stop_cmd), stdout=subprocess.DEVNULL)
                elif stopper is not None and i == args.stop_after + 1 and stopper.wait(60) != 0:
                    # the stop overlapped job stop_after; the jobs after it run with the worker gone
                    raise CheckFailed(f"{args.stop_cmd!r} failed (exit {stopper.returncode})")
                remote = pool.run_job(job)
                local = run_job(job, backend="numpy")
                agree = float(np.mean(remote.inliers_h == local.inliers_h) + np.mean(remote.inliers_f == local.inliers_f)) / 2
                if remote.model != local.model or agree < 0.99:
                    raise CheckFailed(f"job {i}: remote {remote.model} ({remote.backend}) vs numpy {local.model}, inlier masks agree {agree:.3f}")
            ms = (time.perf_counter() - t0) * 1e3 / args.jobs
            retries = pool.retries
    finally:
        session.close()
    time.sleep(1.0)  # GET /workers answers from a 0.5 s cache
    after = {wid: w["jobs_served"] for wid, w in serving_workers(args.api).items()}
    served = {wid: after[wid] - before[wid] for wid in before if wid in after}
    gone = sorted(set(before) - set(after))
    idle = sorted(wid for wid in expected if wid in after and served[wid] < 1)
    print(f"{args.jobs} ransac_hf jobs, all correct, {ms:.0f} ms each (incl. the local numpy check); "
          f"served per worker: {served}; pool retries: {retries}" + (f"; gone: {gone}" if gone else ""))  # fmt: skip
    if args.stop_cmd and not gone:
        raise CheckFailed(f"after {args.stop_cmd!r} every worker still serves: {sorted(after)}")
    if idle:
        raise CheckFailed(f"workers {idle} served no job (served: {served})")
    return 0


def synthetic_poses(frames: int):
    """A deterministic camera path (T_wc): forward motion with a slow turn."""
    import numpy as np

    out = []
    for i in range(frames):
        a = 0.01 * i
        T = np.eye(4)
        T[:3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
        T[:3, 3] = [0.1 * np.sin(a), 0.0, 0.5 * i]
        out.append(T)
    return out


def cmd_store_put(args) -> int:
    """Write a run of synthetic poses straight into the store (as the mapper would)."""
    from hetslam.store import SqliteStore
    from hetslam.store.records import PoseRecord

    with SqliteStore(args.db) as store:
        store.put_poses(args.run, [PoseRecord(i, 0.1 * i, T, "OK") for i, T in enumerate(synthetic_poses(args.frames))])
    print(f"stored run {args.run}: {args.frames} poses in {args.db}")
    return 0


def cmd_store_get(args) -> int:
    """GET /runs/{run}/trajectory?format=json has the poses store-put wrote, unchanged."""
    import numpy as np

    got = get_json(f"{args.api}/runs/{args.run}/trajectory?format=json")
    if got["count"] != args.frames:
        raise CheckFailed(f"run {args.run}: {got['count']} poses over REST, expected {args.frames}")
    want = synthetic_poses(args.frames)
    worst = max(float(np.abs(np.asarray(p["T_wc"]) - T).max()) for p, T in zip(got["poses"], want))
    if worst > 1e-9:
        raise CheckFailed(f"run {args.run}: poses differ from those stored by up to {worst:g}")
    print(f"run {args.run}: {got['count']} poses over REST, identical to those stored")
    return 0


def cmd_trajectory(args) -> int:
    """The run served over REST has a record for every frame of the dataset, and its ATE against
    the ground truth is within --tolerance (relative) of the in-process run's (--reference)."""
    import tempfile
    from pathlib import Path

    from hetslam.eval import evaluate
    from hetslam.io import open_dataset

    ds = open_dataset(args.dataset)
    if ds.groundtruth_path is None:
        raise CheckFailed(f"dataset {args.dataset} has no ground truth")
    n = args.frames or len(ds)
    frames = get_json(f"{args.api}/runs/{args.run}/trajectory?format=json&all_frames=true")
    indices = sorted(p["frame_index"] for p in frames["poses"])
    if indices != list(range(n)):
        missing = sorted(set(range(n)) - set(indices))
        raise CheckFailed(f"run {args.run}: {len(indices)} frame records over REST for {n} frames; missing {missing[:20]}")
    posed = sum(p["T_wc"] is not None for p in frames["poses"])
    if args.reference is None:
        print(f"run {args.run}: all {n} frames over REST, {posed} posed")
        return 0
    text = get_bytes(f"{args.api}/runs/{args.run}/trajectory?format=tum", timeout_s=10).decode()
    with tempfile.TemporaryDirectory() as tmp:
        served = Path(tmp) / "served.tum"
        served.write_text(text)
        got = evaluate(served, ds.groundtruth_path)
    ref = evaluate(args.reference, ds.groundtruth_path)
    rel = abs(got["ate_rmse_m"] - ref["ate_rmse_m"]) / ref["ate_rmse_m"]
    print(f"run {args.run}: {len(indices)} frames, {posed} posed; ATE {got['ate_rmse_m']:.3f} m over {got['matched_poses']} poses "
          f"vs in-process {ref['ate_rmse_m']:.3f} m over {ref['matched_poses']} ({100 * rel:.1f} % apart, allowed {100 * args.tolerance:.0f} %)")  # fmt: skip
    if rel > args.tolerance:
        raise CheckFailed(f"ATE {got['ate_rmse_m']:.3f} m is {100 * rel:.1f} % from the in-process {ref['ate_rmse_m']:.3f} m")
    return 0


def cmd_snapshot(args) -> int:
    """Write {worker id: jobs served} of the serving workers to a file (for served-since)."""
    served = {wid: w["jobs_served"] for wid, w in serving_workers(args.api).items()}
    with open(args.out, "w") as f:
        json.dump(served, f)
    print(f"jobs served so far: {served}")
    return 0


def cmd_served_since(args) -> int:
    """Every given worker (default: every one in the snapshot still serving) served jobs since it."""
    time.sleep(1.0)  # GET /workers answers from a 0.5 s cache
    with open(args.snapshot) as f:
        before = json.load(f)
    now = {wid: w["jobs_served"] for wid, w in serving_workers(args.api).items()}
    delta = {wid: n - before.get(wid, 0) for wid, n in now.items()}
    ids = args.ids or [wid for wid in before if wid in now]
    missing = [wid for wid in ids if wid not in now]
    if missing:
        raise CheckFailed(f"workers {missing} are not serving (serving: {sorted(now)})")
    idle = [wid for wid in ids if delta[wid] < 1]
    print(f"jobs served since the snapshot: {delta}")
    if idle:
        raise CheckFailed(f"workers {idle} served no job since the snapshot ({delta})")
    return 0


def cmd_wait_frames(args) -> int:
    """Block until run --run has at least --frames frames in the store (GET /runs/{run}/status)."""
    deadline = time.monotonic() + args.timeout
    seen = 0
    while time.monotonic() < deadline:
        try:
            seen = get_json(f"{args.api}/runs/{args.run}/status")["frames_seen"]
        except CheckFailed:
            seen = 0  # 404 until the run's first frame is stored
        if seen >= args.frames:
            print(f"run {args.run}: {seen} frames seen")
            return 0
        time.sleep(0.2)
    raise CheckFailed(f"run {args.run}: {seen} frames after {args.timeout:.0f} s, waited for {args.frames}")


def cmd_forged(args) -> int:
    """A secure deployment: a ResetMap on the run's keyframes key, sent with the feeder's certificate
    (only trackers may put keyframes), is refused and counted by the router, and the run's stored
    keyframes and map points stay as they were."""
    from hetslam.services.health import query_health
    from hetslam.transport import codec, keys
    from hetslam.transport.proto_gen import slam_pb2
    from hetslam.transport.session import open_session

    def counted(session) -> int:
        (h,) = query_health(session, "router", timeout_s=3.0)
        return sum(r["count"] for r in h["refused"] if (r["role"], r["flow"], r["message"]) == ("feeder", "ingress", "Put"))

    def stored() -> dict:  # what the store has of the run (a reset map would empty it)
        (run,) = [r for r in get_json(f"{args.api}/runs") if r["run"] == args.run]
        return {k: run[k] for k in ("keyframes", "map_points", "posed_frames")}

    before = stored()
    session = open_session("client", [args.router], role="feeder")
    try:
        n0 = counted(session)
        payload, encoding = codec.encode(slam_pb2.ResetMap(run=args.run))
        session.put(keys.keyframes(args.run), payload, encoding=encoding)
        deadline = time.monotonic() + 15
        while counted(session) < n0 + 1:
            if time.monotonic() > deadline:
                raise CheckFailed("the router did not count the feeder's forged ResetMap as refused")
            time.sleep(0.2)
        time.sleep(2.0)  # had it got through, the mapper would have dropped the run's map by now
    finally:
        session.close()
    after = stored()
    if after != before:
        raise CheckFailed(f"run {args.run} changed after a refused ResetMap: {before} -> {after}")
    print(f"forged ResetMap refused and counted; run {args.run}: {after['keyframes']} keyframes, {after['map_points']} points kept")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="checks.py", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    w = sub.add_parser("workers", help="wait until exactly N workers are serving (GET /workers)")
    w.add_argument("--api", required=True)
    w.add_argument("--expect", type=int, required=True)
    w.add_argument("--timeout", type=float, default=60.0)
    w.set_defaults(func=cmd_workers)
    j = sub.add_parser("jobs", help="send RANSAC jobs through the router; each given worker must serve some")
    j.add_argument("--api", required=True)
    j.add_argument("--router", required=True)
    j.add_argument("--jobs", type=int, default=12)
    j.add_argument("--served-by", nargs="*", help="worker ids that must serve jobs (default: all serving now)")
    j.add_argument("--stop-cmd", help="command that stops a worker, run while job --stop-after is in flight")
    j.add_argument("--stop-after", type=int, default=3)
    j.set_defaults(func=cmd_jobs)
    sp = sub.add_parser("store-put", help="write a synthetic run into a store file")
    sp.add_argument("--db", required=True)
    sp.add_argument("--run", required=True)
    sp.add_argument("--frames", type=int, default=50)
    sp.set_defaults(func=cmd_store_put)
    sg = sub.add_parser("store-get", help="the run written by store-put is served unchanged over REST")
    sg.add_argument("--api", required=True)
    sg.add_argument("--run", required=True)
    sg.add_argument("--frames", type=int, default=50)
    sg.set_defaults(func=cmd_store_get)
    t = sub.add_parser("trajectory", help="every frame over REST; ATE within a tolerance of the in-process run")
    t.add_argument("--api", required=True)
    t.add_argument("--run", required=True)
    t.add_argument("--dataset", required=True)
    t.add_argument("--reference", help="the in-process run's trajectory (TUM), e.g. out/run/trajectory.tum; "
                                       "without it only the frames are checked")
    t.add_argument("--frames", type=int, help="frames the run must have (default: the dataset's)")
    t.add_argument("--tolerance", type=float, default=0.10)
    t.set_defaults(func=cmd_trajectory)
    sn = sub.add_parser("snapshot", help="save jobs served per worker")
    sn.add_argument("--api", required=True)
    sn.add_argument("--out", required=True)
    sn.set_defaults(func=cmd_snapshot)
    ss = sub.add_parser("served-since", help="the given workers served jobs since the snapshot")
    ss.add_argument("--api", required=True)
    ss.add_argument("--snapshot", required=True)
    ss.add_argument("--ids", nargs="*")
    ss.set_defaults(func=cmd_served_since)
    wf = sub.add_parser("wait-frames", help="wait until a run has N frames in the store")
    wf.add_argument("--api", required=True)
    wf.add_argument("--run", required=True)
    wf.add_argument("--frames", type=int, required=True)
    wf.add_argument("--timeout", type=float, default=120.0)
    wf.set_defaults(func=cmd_wait_frames)
    fg = sub.add_parser("forged", help="secure deployment: a feeder's ResetMap is refused, counted, the run unchanged")
    fg.add_argument("--api", required=True)
    fg.add_argument("--router", required=True)
    fg.add_argument("--run", required=True)
    fg.set_defaults(func=cmd_forged)
    args = p.parse_args(argv)
    try:
        return args.func(args)
    except CheckFailed as exc:
        print(f"check failed: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
