"""services/process.StopSignal: a SIGTERM, or set() from another thread, ends wait(); the handler
takes no lock (a handler that called Event.set() once deadlocked `hetslam up` on SIGTERM: py-spy
showed the main thread inside Event.wait, interrupted, waiting in the handler for the Event's own lock)."""

from __future__ import annotations

import os
import signal
import threading
import time

from hetslam.services.process import StopSignal


def test_a_signal_ends_the_wait_soon_and_is_named():
    stop = StopSignal()
    try:
        timer = threading.Timer(0.05, os.kill, (os.getpid(), signal.SIGTERM))
        t0 = time.monotonic()
        timer.start()
        assert stop.wait(10) and stop.received == "SIGTERM"
        assert time.monotonic() - t0 < 2 * StopSignal.POLL_S + 1.0
        timer.join()
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.default_int_handler)


def test_set_from_another_thread_ends_the_wait_and_a_timeout_returns_false():
    stop = StopSignal()
    try:
        assert stop.wait(0.2) is False and not stop.is_set()
        threading.Timer(0.05, stop.set).start()
        assert stop.wait(10) and stop.received is None
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.default_int_handler)
