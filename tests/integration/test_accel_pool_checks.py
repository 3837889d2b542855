"""Workers are checked, not trusted: four hostile workers (real Zenoh client processes with worker
tokens and job queryables, tests/integration/fake_worker.py) beside one real worker. Their wrong
answers are caught by the pool's checks and late ones by its timeout; each is quarantined by its
circuit breaker, and a tracker on KITTI initializes exactly as with the real worker alone.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
from needs import import_or_skip

zenoh = import_or_skip("zenoh", "zenoh", "eclipse-zenoh (the 'services' extra) is not installed")

from zenoh_procs import Proc, client_session, start_router, start_worker  # noqa: E402

from hetslam.accel import NormalizeJob, OrbJob, RansacJob, run_job  # noqa: E402
from hetslam.accel.scenes import two_view_scene  # noqa: E402
from hetslam.services.pool import WorkerPool  # noqa: E402

FAKES = {"f-identity": "identity", "f-transposed": "transposed", "f-silent1": "silent", "f-silent2": "silent"}
TIMEOUT_S = 1.5  # per attempt: what a silent worker costs the job it holds
INIT_FRAMES = 12  # KITTI 07 initializes within its first frames


def _kitti(kitti07, n: int):
    import cv2

    return [cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for p in sorted((kitti07 / "rgb").glob("*.png"))[:n]]


def _initialize(pool: WorkerPool, frames, settings) -> dict:
    """A run's tracker up to its initialization, its RANSAC through `pool`: -> what it built."""
    from hetslam.map.messages import InitialMap
    from hetslam.system.components import SlamComponents, SlamOptions

    sent = []
    comps = SlamComponents(SlamOptions(relocalization=False, loop_closing=False, accel="numpy"))
    tracker = comps.tracker(settings, sent.append, run="checks", run_job=pool.run_job)
    for i, img in enumerate(frames):
        if tracker.track(i, i * 0.1, img).state.value == "OK":
            break
    init = next((m for m in sent if isinstance(m, InitialMap)), None)
    assert init is not None, "the run did not initialize"
    return {"frame": i, "kf_frames": [k.frame_index for k in init.keyframes],
            "kf_poses": np.stack([k.T_cw for k in init.keyframes]), "points": np.stack([p.pos for p in init.points])}


def _start_fakes(tmp: Path, endpoint: str) -> dict[str, Proc]:
    here = Path(__file__).parent
    return {wid: Proc([str(here / "fake_worker.py"), "--connect", endpoint, "--worker-id", wid, "--behaviour", b],
                      tmp / f"fake-{wid}.log") for wid, b in FAKES.items()}  # fmt: skip


def test_fake_workers_are_quarantined_and_the_run_initializes_as_with_the_real_worker(tmp_path, kitti07):
    from hetslam.io import find_settings, load_settings

    frames = _kitti(kitti07, INIT_FRAMES)
    settings = load_settings(find_settings("KITTI04-12")).with_image_size(frames[0].shape[1], frames[0].shape[0])
    router, endpoint = start_router(tmp_path)
    procs = [start_worker(tmp_path, endpoint, "real")]
    session = client_session(endpoint)
    try:
        with WorkerPool(session, timeout_s=10.0, fallback=False) as alone:
            assert alone.wait_for_workers(1, 30.0) == 1
            want = _initialize(alone, frames, settings)
            assert alone.stats()["workers"]["real"]["ok"] >= 1

        fakes = _start_fakes(tmp_path, endpoint)
        procs += fakes.values()
        pool = WorkerPool(session, timeout_s=TIMEOUT_S, max_attempts=5, breaker_base_s=60.0)
        try:
            assert pool.wait_for_workers(5, 30.0) == 5, [p.log() for p in procs]
            time.sleep(0.5)  # a token can be seen before its queryables are routable
            # every worker gets jobs until each fake has answered wrong or late once
            jobs = []
            for seed in range(6):
                x1, x2, _ = two_view_scene(400, outliers=0.2, seed=seed)
                jobs.append(RansacJob(x1, x2, iterations=60, sigma=1.0, seed=seed))
            n1, n2, _ = two_view_scene(300, seed=3)
            jobs.insert(1, NormalizeJob(n1, n2))
            jobs.insert(3, OrbJob(frames[5], n_features=1000))
            for job in jobs:
                got, ref = pool.run_job(job), run_job(job)
                for name in ("H21", "F21", "inliers_h", "T1", "uv", "desc"):
                    if hasattr(ref, name):
                        assert np.array_equal(getattr(got, name), getattr(ref, name), equal_nan=name.endswith("21")), name
            stats = pool.stats()["workers"]
            for wid, behaviour in FAKES.items():
                s = stats[wid]
                assert s["breaker"]["state"] == "open" and s["breaker"]["quarantines"] == 1, (wid, s)
                assert s["ok"] == 0
                # silent: its get timed out (or, had its queryable not been routable yet, ended with no reply)
                assert (s["timeouts"] + s["lost"] if behaviour == "silent" else s["wrong"]) == 1, (wid, s)
            assert stats["real"]["ok"] >= 1 and stats["real"]["breaker"]["state"] == "closed"

            # with the fakes quarantined the run's jobs go to the real worker only: same initialization
            got = _initialize(pool, frames, settings)
            assert got["frame"] == want["frame"] and got["kf_frames"] == want["kf_frames"]
            assert np.array_equal(got["kf_poses"], want["kf_poses"]) and np.array_equal(got["points"], want["points"])
            after = pool.stats()
            assert all(after["workers"][w]["sent"] == stats[w]["sent"] for w in FAKES), "a quarantined worker got a job"
            assert after["workers"]["real"]["ok"] > stats["real"]["ok"]  # and none waited on a silent one
        finally:
            pool.close()
    finally:
        session.close()
        for p in procs:
            p.stop()
        router.stop()


def test_a_quarantined_worker_is_probed_after_its_backoff_and_closes_on_a_good_answer(tmp_path):
    """A real worker that hung (SIGSTOP) times out, is quarantined, and after its backoff (and
    SIGCONT) gets one probe job; the good answer closes its breaker."""
    import signal

    router, endpoint = start_router(tmp_path)
    worker = start_worker(tmp_path, endpoint, "wp")
    session = client_session(endpoint)
    try:
        with WorkerPool(session, timeout_s=1.0, breaker_base_s=2.0) as pool:
            assert pool.wait_for_workers(1, 30.0) == 1
            x1, x2, _ = two_view_scene(300, outliers=0.2, seed=5)
            job = RansacJob(x1, x2, iterations=40, seed=5)
            want = run_job(job)
            assert np.array_equal(pool.run_job(job).inliers_h, want.inliers_h)
            worker.signal(signal.SIGSTOP)
            assert np.array_equal(pool.run_job(job).inliers_h, want.inliers_h)  # timed out, then the local fallback
            s = pool.stats()
            assert s["workers"]["wp"]["timeouts"] == 1 and s["workers"]["wp"]["breaker"]["state"] == "open"
            pool.run_job(job)  # quarantined: straight to the fallback, no wait
            assert pool.stats()["workers"]["wp"]["sent"] == 2 and pool.stats()["local_fallbacks"] == 2
            worker.signal(signal.SIGCONT)
            time.sleep(2.2)
            assert np.array_equal(pool.run_job(job).inliers_h, want.inliers_h)
            s = pool.stats()["workers"]["wp"]
            assert s["ok"] == 2 and s["breaker"]["state"] == "closed" and s["breaker"]["quarantines"] == 1, s
    finally:
        session.close()
        worker.stop()
        router.stop()


@pytest.mark.parametrize("events, state", [
    ([("fail", 0.0)], "open"),
    ([("fail", 0.0), ("allows", 1.9)], "open"),
    ([("fail", 0.0), ("allows", 2.0)], "half_open"),
    ([("fail", 0.0), ("allows", 2.0), ("fail", 2.5), ("allows", 5.0)], "open"),  # backoff doubled: 4 s
    ([("fail", 0.0), ("allows", 2.0), ("fail", 2.5), ("allows", 6.5), ("ok", 6.6)], "closed"),
    ([("fail", 0.0), ("came_back", 0.1)], "half_open"),
])  # fmt: skip
def test_breaker_states(events, state):
    from hetslam.services.breaker import CircuitBreaker

    b = CircuitBreaker(base_s=2.0, max_s=60.0)
    for what, t in events:
        if what == "fail":
            b.failure(t, "timeout")
        elif what == "ok":
            b.success()
        elif what == "came_back":
            b.came_back()
        else:
            b.allows(t)
    assert b.state == state
    if state == "half_open":
        assert b.allows(100.0)
        b.begin()
        assert not b.allows(100.0), "one probe at a time"


def test_under_the_services_fake_workers_are_listed_quarantined_and_the_run_initializes(tmp_path, kitti07):
    """The issue's setting: a topology with one real worker (`hetslam up --workers 1`), the fakes
    beside it, a KITTI run fed at rate max. /workers lists all five (the fakes from the tracker's
    pool view, they answer no capabilities query), the fakes that got a job are quarantined and
    counted in /metrics, and the run initializes at the frame and with the poses of a run made
    before the fakes came."""
    httpx = pytest.importorskip("httpx", reason="httpx is not installed")
    from hetslam.services.feed import feed
    from hetslam.services.topology import Topology

    n = 15
    topo = Topology(tmp_path / "topo", workers=1, router_port=0, api_port=0, tracker_args=("--pool-timeout-s", str(TIMEOUT_S)))
    fakes = {}
    try:
        topo.start()
        session = topo.session()
        api = httpx.Client(base_url=topo.api_url, timeout=30)
        try:
            before = feed(session, str(kitti07), "alone", rate="max", max_frames=n)
            fakes = _start_fakes(tmp_path, topo.endpoint)
            deadline = time.monotonic() + 30
            while len(api.get("/workers").json()) < 5 and time.monotonic() < deadline:
                time.sleep(0.3)
            time.sleep(0.5)
            after = feed(session, str(kitti07), "with-fakes", rate="max", max_frames=n)
            workers = {w["worker_id"]: w for w in api.get("/workers").json()}
            metrics = api.get("/metrics").text
            raw = {r: api.get(f"/runs/{r}/trajectory", params={"format": "json", "all_frames": True, "raw": True}).json()["poses"]
                   for r in ("alone", "with-fakes")}  # fmt: skip
        finally:
            api.close()
            session.close()
    finally:
        for p in fakes.values():
            p.stop()
        topo.stop()
    assert set(workers) == {"w0", *FAKES}, workers
    tried = [w for w in FAKES if workers[w]["pool"]["tracker"]["sent"] > 0]
    assert tried, workers
    for wid in tried:
        w = workers[wid]
        assert w["quarantined"] and w["status"] == "no capabilities answer", w
        view = w["pool"]["tracker"]
        assert view["ok"] == 0 and view["wrong"] + view["timeouts"] >= 1 and view["quarantines"] >= 1, view
        assert f'hetslam_worker_quarantined{{worker="{wid}"}} 1' in metrics
    assert not workers["w0"]["quarantined"] and workers["w0"]["pool"]["tracker"]["ok"] >= 1
    assert "hetslam_workers 5" in metrics and "hetslam_worker_wrong_results_total" in metrics
    first_ok = [min(i for i, s in r.outcomes.items() if s == "OK") for r in (before, after)]
    assert first_ok[0] == first_ok[1]
    init = {r: [p for p in raw[r] if p["frame_index"] <= first_ok[0]] for r in raw}
    assert [p["state"] for p in init["alone"]] == [p["state"] for p in init["with-fakes"]]
    for a, b in zip(init["alone"], init["with-fakes"]):
        assert (a["T_wc"] is None and b["T_wc"] is None) or np.allclose(a["T_wc"], b["T_wc"], atol=1e-9), (a, b)
