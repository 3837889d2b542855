"""Live input from a recorded dataset: frames released at their timestamps, as a camera delivers them.

A camera does not wait for the tracker. `LiveCamera` reads the dataset in a thread of its own and
puts each frame, at its timestamp (relative to the first), into a one-frame slot; the tracker takes
whatever is newest when it is free. A frame replaced in the slot before the tracker took it is
dropped, and the drop is reported with the frame that replaced it, so every frame of the dataset has
an outcome (tracked, lost, ... or DROPPED). Reading and decoding happen before a frame's release time
(a camera's exposure and transfer happen before it delivers), so decoding costs the tracker nothing.

Only the standard library here: benchmarks load this file next to older trees to drive their
SlamSystem in the same way.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Iterator


@dataclass(frozen=True)
class DroppedFrame:
    index: int
    timestamp: float
    reason: str


class LatestSlot:
    """One frame held for the consumer; putting a new one drops the untaken one (the newest wins).

    put() and take() are the whole policy; LiveCamera adds the clock and the thread. Thread-safe."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._item: Any = None
        self._drops: list[DroppedFrame] = []
        self._closed = False

    def put(self, item, index: int, timestamp: float) -> None:
        with self._cond:
            if self._item is not None:
                old_index, old_ts, _ = self._item
                self._drops.append(DroppedFrame(
                    old_index, old_ts, f"dropped: frame {index} arrived before the tracker was free to take this "
                                       "one (live input: the newest frame is tracked)"))
            self._item = (index, timestamp, item)
            self._cond.notify_all()

    def report(self, error: BaseException) -> None:
        """An unreadable frame: handed to the consumer with the drops, in order."""
        with self._cond:
            self._drops.append(error)
            self._cond.notify_all()

    def close(self) -> None:
        """No more frames: take() returns what is left, then None."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    def take(self, timeout_s: float | None = None):
        """-> (item, events since the last take): the newest frame (None if there is none yet) and the
        DroppedFrame records and reported errors, in order. Waits until there is either; (None, []) once
        closed and empty, or after timeout_s."""
        with self._cond:
            self._cond.wait_for(lambda: self._item is not None or self._drops or self._closed, timeout=timeout_s)
            item = None if self._item is None else self._item[2]
            self._item = None
            drops, self._drops = self._drops, []
            return item, drops


class LiveCamera:
    """Releases `frames` (items with .index and .timestamp, or exceptions for unreadable frames) at
    their timestamps, scaled by 1/speed, into a LatestSlot. Iterate to get (item, events) pairs: the
    newest frame when the consumer asks (None when only events came), and the DroppedFrame records and
    unreadable-frame errors since its last ask."""

    def __init__(self, frames: Iterable, speed: float = 1.0, clock: Callable[[], float] = time.monotonic) -> None:
        if not speed > 0:
            raise ValueError(f"speed must be > 0, got {speed!r}")
        self._frames = frames
        self._speed = speed
        self._clock = clock
        self.slot = LatestSlot()
        self.released = 0
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._deliver, name="hetslam-live-camera", daemon=True)
        self.started_at: float | None = None

    def _deliver(self) -> None:
        t0 = ts0 = None
        try:
            for item in self._frames:
                if self._stop.is_set():
                    return
                if isinstance(item, BaseException):  # unreadable: reported at once
                    self.slot.report(item)
                    continue
                ts = float(item.timestamp)
                if t0 is None:
                    t0, ts0 = self._clock(), ts
                    self.started_at = t0
                delay = t0 + (ts - ts0) / self._speed - self._clock()
                if delay > 0 and self._stop.wait(delay):
                    return
                self.released += 1
                self.slot.put(item, int(item.index), ts)
        except BaseException as exc:  # the consumer reports it
            self.error = exc
        finally:
            self.slot.close()

    def __iter__(self) -> Iterator:
        self._thread.start()
        try:
            while True:
                item, events = self.slot.take()
                if item is None and not events:
                    if self.error is not None:
                        raise self.error
                    return
                yield item, events
        finally:
            self.close()

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5)
