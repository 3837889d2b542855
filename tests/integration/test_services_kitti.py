"""The whole service topology on real KITTI frames: router, 2 accelerator workers, mapper, tracker and
REST API as real processes on loopback (started here, stopped by PID), fed with `hetslam feed`'s
feeder at rate max.

One topology serves the module; the in-process reference run is the session's `hetslam run --eval`
on the same frames (mode offline; tests/conftest.py kitti07_cli_run, which test_kitti_end_to_end.py
checks), made before the topology starts. Order matters and is kept by pytest's file order:
a full run -> a hard mapper restart -> two runs at once while a worker is killed.
"""

from __future__ import annotations

import csv
import json
import threading
import time
from pathlib import Path

import pytest
from needs import import_or_skip

import_or_skip("zenoh", "zenoh", "eclipse-zenoh (the 'services' extra) is not installed")
httpx = pytest.importorskip("httpx", reason="httpx is not installed")

from hetslam.eval import evaluate  # noqa: E402
from hetslam.services.feed import feed  # noqa: E402
from hetslam.services.health import query_health  # noqa: E402
from hetslam.services.topology import Topology  # noqa: E402

pytestmark = pytest.mark.slow
SETTINGS = "KITTI04-12"
N_FRAMES = 160
N_SMALL = 40  # frames of each of the two concurrent runs
OUTCOME_STATES = {"OK", "LOST", "NOT_INITIALIZED", "INITIALIZING"}

@pytest.fixture(scope="module")
def world(kitti07, kitti07_cli_run, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("services-kitti")
    topo = Topology(tmp / "topo", workers=2, router_port=0, api_port=0, settings=SETTINGS)
    try:
        topo.start()
        session = topo.session()
        try:
            yield {"topo": topo, "session": session, "ref": kitti07_cli_run[0], "tmp": tmp,
                   "api": httpx.Client(base_url=topo.api_url, timeout=30), "kitti": kitti07}  # fmt: skip
        finally:
            session.close()
    finally:
        topo.stop()


def _reference(world) -> dict:
    """The in-process run's ATE (its eval.json) and its number of tracked (OK) frames."""
    out = world["ref"]
    result = json.loads((out / "eval.json").read_text())
    with open(out / "states.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == N_FRAMES
    return {"ate_rmse_m": result["ate_rmse_m"], "ate_percent": result["ate_percent"], "frames": len(rows),
            "tracked": sum(r["state"] == "OK" for r in rows)}


def _all_frames(api, run: str) -> list[dict]:
    r = api.get(f"/runs/{run}/trajectory", params={"format": "json", "all_frames": True, "raw": True})
    assert r.status_code == 200, r.text
    return r.json()["poses"]


def _ate(world, run: str) -> dict:
    text = world["api"].get(f"/runs/{run}/trajectory", params={"format": "tum"}).text
    path = world["tmp"] / f"{run}.tum"
    path.write_text(text)
    return evaluate(path, world["kitti"] / "groundtruth.txt")


def _tracker_health(session) -> dict:
    (h,) = query_health(session, "tracker")
    return h


def _assert_every_frame_has_an_outcome(frames: list[dict], n: int) -> None:
    assert [f["frame_index"] for f in frames] == list(range(n))
    for f in frames:
        assert f["state"] in OUTCOME_STATES, f
        assert (f["T_wc"] is not None) == (f["state"] == "OK"), f
        if f["state"] != "OK":
            assert f["reason"], f"frame {f['frame_index']} is {f['state']} without a reason"


def test_full_run_matches_the_in_process_run_and_uses_both_workers(world):
    summary = feed(world["session"], str(world["kitti"]), "kitti-a", rate="max", max_frames=N_FRAMES)
    assert summary.sent == N_FRAMES and len(summary.outcomes) == N_FRAMES
    time.sleep(1.0)  # the mapper's last updates reach the store
    frames = _all_frames(world["api"], "kitti-a")
    _assert_every_frame_has_an_outcome(frames, N_FRAMES)

    services = _ate(world, "kitti-a")
    ref = _reference(world)
    print(f"\nATE services {services['ate_rmse_m']:.4f} m ({services['ate_percent']:.3f} %, {services['matched_poses']} poses) "
          f"vs in-process {ref['ate_rmse_m']:.4f} m ({ref['ate_percent']:.3f} %, {ref['tracked']} tracked); "
          f"services {summary.fps:.2f} frames/s")  # fmt: skip
    # Both runs are concurrent modes (the in-process one offline), so neither repeats frame for
    # frame: the in-process ATE alone varies 0.31-0.37 % between runs of one tree on this subset. The services
    # must meet the accuracy the in-process run is held to (at most 0.4 % of the path, ORB-SLAM2's
    # 0.30-0.37 % on these frames) and stay near this run's in-process figure.
    assert services["ate_percent"] <= 0.40, services
    assert services["ate_rmse_m"] <= 1.25 * ref["ate_rmse_m"], (services["ate_rmse_m"], ref["ate_rmse_m"])
    assert services["matched_poses"] >= 0.95 * ref["tracked"]

    workers = {w["worker_id"]: w for w in world["api"].get("/workers").json()}
    assert set(workers) == {"w0", "w1"}
    assert all(w["jobs_served"] > 0 for w in workers.values()), workers
    status = world["api"].get("/runs/kitti-a/status").json()
    assert status["frames_seen"] == N_FRAMES and status["frames_dropped"] == 0
    assert world["api"].get("/runs/kitti-a/keyframes").json()["count"] > 2


def test_restarting_the_mapper_loses_no_stored_trajectory(world):
    api, topo = world["api"], world["topo"]
    before = api.get("/runs/kitti-a/trajectory", params={"format": "json", "all_frames": True}).json()
    kfs_before = api.get("/runs/kitti-a/keyframes").json()
    assert before["count"] == N_FRAMES
    topo.restart("mapper", hard=True)  # SIGKILL: no orderly flush
    topo.wait_ready(60, world["session"])
    after = api.get("/runs/kitti-a/trajectory", params={"format": "json", "all_frames": True}).json()
    assert after == before
    assert api.get("/runs/kitti-a/keyframes").json() == kfs_before


def test_two_runs_at_once_keep_separate_maps_while_a_worker_is_killed(world):
    session, topo, api = world["session"], world["topo"], world["api"]
    sent_before = _tracker_health(session)["pool"]["workers"]["w1"]["sent"]
    results: dict[str, object] = {}

    def run(name):
        try:
            results[name] = feed(session, str(world["kitti"]), name, rate="max", max_frames=N_SMALL)
        except Exception as exc:  # surfaced below
            results[name] = exc

    threads = [threading.Thread(target=run, args=(n,)) for n in ("kitti-b", "kitti-c")]
    for t in threads:
        t.start()
    # kill w1 as soon as the tracker routed one of these runs' initialization jobs to it
    deadline = time.monotonic() + 120
    while _tracker_health(session)["pool"]["workers"]["w1"]["sent"] == sent_before and time.monotonic() < deadline:
        time.sleep(0.05)
    topo.services["worker-w1"].kill()
    for t in threads:
        t.join(600)
    for name in ("kitti-b", "kitti-c"):
        assert not isinstance(results[name], Exception), results[name]
        assert len(results[name].outcomes) == N_SMALL
    time.sleep(1.0)

    pool = _tracker_health(session)["pool"]
    assert pool["local_fallbacks"] == 0  # w0 took every job w1 could not answer
    assert pool["workers"]["w0"]["bad_job"] == 0 and pool["workers"]["w0"]["ok"] > 0
    for name in ("kitti-b", "kitti-c"):
        frames = _all_frames(api, name)
        _assert_every_frame_has_an_outcome(frames, N_SMALL)
        assert not any("WorkerPool" in f["reason"] or "no worker" in f["reason"] for f in frames)
        kfs = api.get(f"/runs/{name}/keyframes").json()["keyframes"]
        assert kfs and max(k["frame_index"] for k in kfs) < N_SMALL  # run a's keyframes (to frame 159) are not here
        # each run's trajectory stands on its own map: a shared or mixed map would not track this well
        assert _ate(world, name)["ate_percent"] < 2.0
    # run a was not touched by the others
    assert len(_all_frames(api, "kitti-a")) == N_FRAMES
    health = {h["service"]: h for h in query_health(session)}
    assert set(health["mapper"]["runs"]) >= {"kitti-b", "kitti-c"}
    assert health["mapper"]["runs"]["kitti-b"]["has_map"] and health["mapper"]["runs"]["kitti-c"]["has_map"]
