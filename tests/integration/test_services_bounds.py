"""Bounded inputs and resources of the services, as real processes (router + tracker on loopback):
the PNG bomb and a 64 MB message are refused with the receivers' memory unchanged, the run over
max_runs is refused (and `hetslam feed` says why), an idle run is closed and its thread freed."""

from __future__ import annotations

import os
import time

import cv2
import numpy as np
import pytest
from image_bombs import png_bomb, rss_mb
from needs import import_or_skip
from waiting import wait_until

zenoh = import_or_skip("zenoh", "zenoh", "eclipse-zenoh (the 'services' extra) is not installed")

from hetslam.services.feed import feed, tracker_refusal  # noqa: E402
from hetslam.services.health import query_health, wait_for_service  # noqa: E402
from hetslam.services.router import DEFAULT_MAX_MESSAGE_BYTES, RouterConfig  # noqa: E402
from hetslam.services.topology import Topology  # noqa: E402
from hetslam.services.tracker import DEFAULT_MAX_RUNS, TrackerServiceConfig  # noqa: E402
from hetslam.transport import codec, keys  # noqa: E402
from hetslam.transport import slam_messages as sm  # noqa: E402
from hetslam.transport.errors import ServiceUnavailableError  # noqa: E402

MAX_RUNS = 3
IDLE_S = 10.0
IMG = np.random.default_rng(0).integers(0, 256, (240, 320), dtype=np.uint8)


@pytest.fixture(scope="module")
def services(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bounds")
    topo = Topology(tmp, workers=0, router_port=0, api_port=0,
                    tracker_args=("--max-runs", str(MAX_RUNS), "--run-idle-timeout-s", str(IDLE_S), "--accel", "numpy"))  # fmt: skip
    topo.start_router()  # the router with its default max_message_bytes
    topo.start_tracker()
    session = topo.session()
    try:
        wait_for_service(session, "tracker", 90)
        time.sleep(0.3)
        yield topo, session, tmp
    finally:
        session.close()
        codes = topo.stop()
        assert codes["tracker"] == 0, codes


def _health(session) -> dict:
    (h,) = query_health(session, "tracker")
    return h


def _wait(cond, what: str, timeout_s: float = 30.0):
    return wait_until(cond, what, timeout_s, poll_s=0.1)


def _put_frame(session, run: str, index: int, msg=None) -> None:
    payload, enc = codec.encode(msg if msg is not None else sm.frame_to_proto(run, index, index / 10, IMG))
    session.put(keys.frames(run), payload, encoding=enc, congestion_control=zenoh.CongestionControl.BLOCK)


def test_defaults():
    assert DEFAULT_MAX_RUNS == 200 and TrackerServiceConfig().max_runs == 200
    assert RouterConfig().max_message_bytes == DEFAULT_MAX_MESSAGE_BYTES == 32 * 1024 * 1024
    assert TrackerServiceConfig().max_frame_bytes < RouterConfig().max_message_bytes  # a frame it takes gets through


def test_png_bomb_is_refused_with_the_tracker_memory_unchanged(services):
    topo, session, _ = services
    tracker = topo.services["tracker"]
    rss0, peak0 = rss_mb(tracker.pid)
    msg = sm.frame_to_proto("bomb", 0, 0.0, np.zeros((8, 8), np.uint8))
    msg.image.data, msg.image.width, msg.image.height = png_bomb(20000, 20000), 0, 0
    _put_frame(session, "bomb", 0, msg)
    h = _wait(lambda: (lambda h: h if h["rejected"].get("frames/TOO_LARGE", 0) >= 1 else None)(_health(session)), "the refusal")
    rss1, peak1 = rss_mb(tracker.pid)
    assert peak1 - peak0 < 50 and rss1 - rss0 < 50, (rss0, peak0, rss1, peak1)  # 400 MB never allocated
    assert "bomb" not in h["runs"] and h["live_runs"] == 0
    assert "20000x20000" in tracker_refusal(session, "bomb")  # what `hetslam feed` reports instead of waiting
    assert "20000x20000" in tracker.log_path.read_text() and "TOO_LARGE" in tracker.log_path.read_text()


def test_64mb_message_is_dropped_by_the_router_with_its_memory_unchanged(services):
    topo, session, _ = services
    router = topo.services["router"]
    before = _health(session)["rejected"]
    rss0, _ = rss_mb(router.pid)
    session.put(keys.frames("huge"), os.urandom(64 * 1024 * 1024), encoding=codec.encoding_of(sm.frames_pb2.Frame),
                congestion_control=zenoh.CongestionControl.BLOCK)  # fmt: skip
    time.sleep(3.0)
    rss1, _ = rss_mb(router.pid)
    assert rss1 - rss0 < 50, (rss0, rss1)
    h = _health(session)
    assert h["rejected"] == before and "huge" not in h["runs"]  # never delivered to the tracker


def test_run_over_max_runs_is_refused_then_idle_runs_close_and_free_their_threads(services, tmp_path):
    topo, session, _ = services
    assert _health(session)["run_threads"] == 0
    for r in range(MAX_RUNS):
        _put_frame(session, f"r{r}", 0)
    h = _wait(lambda: (lambda h: h if h["live_runs"] == MAX_RUNS else None)(_health(session)), "three live runs")
    assert h["run_threads"] == MAX_RUNS and h["trackers_in_memory"] == MAX_RUNS, h

    # a fourth run, through `hetslam feed`: refused, and the feed says why instead of waiting its timeout
    folder = tmp_path / "frames"
    folder.mkdir()
    for i in range(3):
        cv2.imwrite(str(folder / f"{i:06d}.png"), IMG)
    t0 = time.monotonic()
    with pytest.raises(ServiceUnavailableError, match=r"refused frame 0: 3 runs are live, the limit is 3 \(max_runs\)"):
        feed(session, str(folder), "r-extra", rate="max", frame_timeout_s=60)
    assert time.monotonic() - t0 < 15
    h = _health(session)
    assert h["rejected"].get("frames/TOO_MANY_RUNS", 0) >= 1 and "r-extra" in h["refused_runs"]
    assert h["live_runs"] == MAX_RUNS and tracker_refusal(session, "r-extra").startswith("3 runs are live")
    assert "refused" in topo.services["tracker"].log_path.read_text()

    # no more frames: after run_idle_timeout_s each run closes, its thread ends
    h = _wait(lambda: (lambda h: h if h["live_runs"] == 0 and h["run_threads"] == 0 and h["trackers_in_memory"] == 0 else None)(
        _health(session)), "the idle runs to close and their threads and trackers to go", IDLE_S + 30)  # fmt: skip
    assert h["runs_closed_idle"] == MAX_RUNS and set(h["closed_runs"]) == {f"r{r}" for r in range(MAX_RUNS)}
    assert h["run_threads"] == 0, h  # the runs' threads ended
    assert h["trackers_in_memory"] == 0, h  # and their trackers (map replica, relocalizer) are freed
    assert h["runs"] == {}
    # a closed run takes no more frames (it would restart with an empty map); a new run takes the slot
    _put_frame(session, "r0", 1)
    _put_frame(session, "r-new", 0)
    h = _wait(lambda: (lambda h: h if h["rejected"].get("frames/RUN_CLOSED", 0) >= 1 and h["live_runs"] == 1 else None)(
        _health(session)), "RUN_CLOSED and the new run")  # fmt: skip
    assert set(h["runs"]) == {"r-new"}
