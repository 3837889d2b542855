"""Live input (hetslam.system.live): the newest frame wins, every frame gets an outcome."""

from __future__ import annotations

import threading
from dataclasses import dataclass

import pytest

from hetslam.errors import FrameError
from hetslam.system.live import DroppedFrame, LatestSlot, LiveCamera


@dataclass
class _Frame:
    index: int
    timestamp: float


def test_a_frame_replaced_before_it_was_taken_is_dropped_naming_its_successor():
    slot = LatestSlot()
    slot.put("a", 0, 0.0)
    slot.put("b", 1, 0.1)
    slot.put("c", 2, 0.2)
    item, events = slot.take()
    assert item == "c"
    assert [(d.index, d.timestamp) for d in events] == [(0, 0.0), (1, 0.1)]
    assert "frame 1 arrived" in events[0].reason and "frame 2 arrived" in events[1].reason
    slot.put("d", 3, 0.3)
    assert slot.take() == ("d", [])


def test_errors_reach_the_consumer_in_order_and_a_closed_slot_ends():
    slot = LatestSlot()
    err = FrameError("frame 4: unreadable")
    slot.put("a", 0, 0.0)
    slot.report(err)
    item, events = slot.take()
    assert item == "a" and events == [err]
    slot.close()
    assert slot.take() == (None, [])


def test_take_waits_for_the_next_frame():
    slot = LatestSlot()
    got = []
    t = threading.Thread(target=lambda: got.append(slot.take(timeout_s=10)))
    t.start()
    slot.put("x", 7, 0.7)
    t.join(timeout=10)
    assert got == [("x", [])]


def test_every_frame_is_taken_or_dropped_once_in_order():
    # timestamps 1 ms apart at 10x speed: the consumer below cannot keep up, whatever the machine
    frames = [_Frame(i, i * 0.001) for i in range(60)]
    taken, dropped = [], []
    for item, events in LiveCamera(frames, speed=10.0):
        dropped += [e.index for e in events if isinstance(e, DroppedFrame)]
        if item is not None:
            taken.append(item.index)
            threading.Event().wait(0.002)  # the consumer's work
    assert sorted(taken + dropped) == list(range(60))
    assert taken == sorted(taken) and taken[-1] == 59  # the last frame is always taken
    assert dropped  # 0.1 ms between releases against 2 ms of work


def test_a_reading_error_of_the_source_is_raised_after_what_was_delivered():
    def frames():
        yield _Frame(0, 0.0)
        raise OSError("disk gone")

    seen = []
    with pytest.raises(OSError, match="disk gone"):
        for item, _ in LiveCamera(frames()):
            seen.append(item.index)
    assert seen == [0]


def test_speed_must_be_positive():
    with pytest.raises(ValueError, match="speed"):
        LiveCamera([], speed=0)
