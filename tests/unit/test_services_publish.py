"""put_result: a message over the router's max_message_bytes is still put, and logged as an error
naming the setting (a router with that limit would drop it silently). A real Zenoh peer session
with a subscriber in the same process."""

from __future__ import annotations

import logging
import threading

from needs import import_or_skip

zenoh = import_or_skip("zenoh", "zenoh", "eclipse-zenoh (the 'services' extra) is not installed")

from hetslam.services.publish import ROUTER_LIMIT_ENV, put_result  # noqa: E402
from hetslam.transport import slam_messages as sm  # noqa: E402
from hetslam.map.messages import ResetMap  # noqa: E402
from hetslam.transport.session import open_session  # noqa: E402


def test_a_message_over_the_router_limit_is_put_and_logged(monkeypatch, caplog):
    session = open_session("peer", connect=(), listen=())
    got = threading.Event()
    sub = session.declare_subscriber("hetslam/run/r/keyframes", lambda s: got.set())
    log = logging.getLogger("test-publish")
    try:
        msg = sm.map_message_to_proto(ResetMap("r" * 50))
        monkeypatch.setenv(ROUTER_LIMIT_ENV, "10")
        with caplog.at_level(logging.INFO, logger="test-publish"):
            size = put_result(session, threading.Lock(), "hetslam/run/r/keyframes", msg, log)
        assert size > 10 and got.wait(5)
        assert any(r.levelno == logging.ERROR and "max_message_bytes" in r.getMessage() for r in caplog.records)
        caplog.clear()
        monkeypatch.setenv(ROUTER_LIMIT_ENV, str(1 << 20))
        with caplog.at_level(logging.INFO, logger="test-publish"):
            put_result(session, threading.Lock(), "hetslam/run/r/keyframes", msg, log)
        assert not [r for r in caplog.records if r.levelno >= logging.ERROR]
    finally:
        sub.undeclare()
        session.close()
