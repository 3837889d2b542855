"""The local-mapping stop handshake between threads (ORB-SLAM2 RequestStop / isStopped / Release), as
hetslam.system.loop_thread uses it: local mapping finishes the keyframe it is on, then pauses until
every request is released; requests are counted; a finished local mapping never blocks a requester."""

from __future__ import annotations

import threading
import time

import pytest

from hetslam.system.loop_thread import LocalMappingStop


class FakeWork:
    """A local-mapping thread: 'keyframes' of a few ms each, pausing between them when asked."""

    def __init__(self, stop: LocalMappingStop, n: int) -> None:
        self.stop, self.n = stop, n
        self.done: list[int] = []
        self.in_keyframe = False
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        for k in range(self.n):
            self.stop.pause_if_requested()
            self.in_keyframe = True
            time.sleep(0.003)
            self.done.append(k)
            self.in_keyframe = False
        self.stop.set_finished()


def test_request_stop_pauses_between_keyframes_and_release_resumes():
    stop = LocalMappingStop()
    work = FakeWork(stop, 200)
    work.thread.start()
    time.sleep(0.02)
    stop.request_stop()
    assert stop.wait_stopped(5.0)
    assert stop.is_stopped and not work.in_keyframe  # stopped means: between two keyframes
    n = len(work.done)
    time.sleep(0.05)
    assert len(work.done) == n  # nothing processed while stopped
    stop.release()
    time.sleep(0.05)
    assert len(work.done) > n and not stop.is_stopped
    work.thread.join(5.0)
    assert work.done == list(range(200))  # every keyframe, in order: a stop delays, never drops


def test_requests_are_counted():
    stop = LocalMappingStop()
    work = FakeWork(stop, 200)
    work.thread.start()
    stop.request_stop()  # a loop correction
    stop.request_stop()  # and a global BA merge
    assert stop.wait_stopped(5.0)
    stop.release()
    n = len(work.done)
    time.sleep(0.05)
    assert stop.is_stopped and len(work.done) == n  # one request is still held
    stop.release()
    work.thread.join(5.0)
    assert work.done == list(range(200))
    with pytest.raises(RuntimeError, match="without a matching"):
        stop.release()


def test_a_finished_local_mapping_does_not_block_a_requester():
    stop = LocalMappingStop()
    work = FakeWork(stop, 3)
    work.thread.start()
    work.thread.join(5.0)
    stop.request_stop()
    assert stop.wait_stopped(1.0) and not stop.is_stopped
    assert not stop.pause_if_requested()  # after the end nothing pauses
    stop.release()


def test_wait_stopped_times_out_while_local_mapping_works():
    stop = LocalMappingStop()
    stop.request_stop()
    assert stop.wait_stopped(0.05) is False  # nobody reached a pause point
    assert stop.stop_requested
    stop.release()
    assert not stop.stop_requested
