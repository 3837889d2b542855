"""The mapper service closes a run that had no keyframes message for run_idle_timeout_s: the run's
thread ends and it leaves the mapper's health (its map and loop closer are let go); a later message
of the run opens it again. Real router and mapper processes on loopback."""

from __future__ import annotations

import pytest
from needs import import_or_skip
from waiting import wait_until

zenoh = import_or_skip("zenoh", "zenoh", "eclipse-zenoh (the 'services' extra) is not installed")

from hetslam.map.messages import ResetMap  # noqa: E402
from hetslam.services.health import query_health, wait_for_service  # noqa: E402
from hetslam.services.mapper import DEFAULT_RUN_IDLE_TIMEOUT_S, MapperServiceConfig  # noqa: E402
from hetslam.services.topology import Topology  # noqa: E402
from hetslam.transport import codec, keys  # noqa: E402
from hetslam.transport import slam_messages as sm  # noqa: E402

IDLE_S = 3.0


@pytest.fixture()
def mapper(tmp_path):
    topo = Topology(tmp_path, workers=0, router_port=0, api_port=0,
                    mapper_args=("--run-idle-timeout-s", str(IDLE_S), "--no-loop-closing"))  # fmt: skip
    topo.start_router()
    topo.start_mapper()
    session = topo.session()
    try:
        wait_for_service(session, "mapper", 90)
        yield topo, session
    finally:
        session.close()
        codes = topo.stop()
        assert codes["mapper"] == 0, codes


def _health(session) -> dict:
    (h,) = query_health(session, "mapper")
    return h


def _wait(session, cond, what: str, timeout_s: float) -> dict:
    return wait_until(lambda: (lambda h: h if cond(h) else None)(_health(session)), what, timeout_s, poll_s=0.2)


def _reset(session, run: str) -> None:
    payload, enc = codec.encode(sm.map_message_to_proto(ResetMap(run)))
    session.put(keys.run_key(run, "keyframes"), payload, encoding=enc, congestion_control=zenoh.CongestionControl.BLOCK)


def test_default_is_longer_than_the_trackers():
    from hetslam.services.tracker import DEFAULT_RUN_IDLE_TIMEOUT_S as TRACKER_IDLE_S

    assert MapperServiceConfig().run_idle_timeout_s == DEFAULT_RUN_IDLE_TIMEOUT_S > TRACKER_IDLE_S


def test_idle_runs_close_and_free_their_threads_then_open_again(mapper):
    _, session = mapper
    for run in ("m0", "m1"):
        _reset(session, run)
    h = _wait(session, lambda h: set(h["runs"]) == {"m0", "m1"}, "two runs", 30)
    assert h["run_threads"] == 2 and h["runs_closed_idle"] == 0, h
    h = _wait(session, lambda h: not h["runs"], "the idle runs to close", IDLE_S + 30)
    assert h["runs_closed_idle"] == 2 and h["run_threads"] == 0, h
    _reset(session, "m0")  # a later message of a closed run: a new RunMapper takes it
    h = _wait(session, lambda h: set(h["runs"]) == {"m0"}, "m0 open again", 30)
    assert h["run_threads"] == 1, h
