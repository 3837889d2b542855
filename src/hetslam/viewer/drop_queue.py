"""A bounded hand-over from the tracking thread to the viewer's thread that never blocks the producer.

When it is full, a new item makes room by dropping the oldest *frame* item queued (a frame's pose,
image and keypoints: the next frame replaces what it shows); map items (map messages, loops) are
kept, since the viewer's map is built from all of them, and are dropped (oldest first) only when no
frame item is left to drop. Every drop is counted by kind."""

from __future__ import annotations

import threading
from collections import Counter, deque

FRAME, MAP = "frame", "map"


class DropQueue:
    def __init__(self, capacity: int = 32) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.capacity = capacity
        self._items: deque = deque()
        self._cond = threading.Condition()
        self._closed = False
        self.dropped: Counter = Counter()  # kind -> items dropped
        self.put_count: Counter = Counter()  # kind -> items offered

    def put(self, kind: str, item) -> None:
        """Queue item (kind FRAME or MAP); never waits. After close() items are dropped (counted)."""
        if kind not in (FRAME, MAP):
            raise ValueError(f"kind must be {FRAME!r} or {MAP!r}, got {kind!r}")
        with self._cond:
            self.put_count[kind] += 1
            if self._closed:
                self.dropped[kind] += 1
                return
            if len(self._items) >= self.capacity:
                self._make_room(kind)
                if len(self._items) >= self.capacity:  # the new frame itself was the one to drop
                    return
            self._items.append((kind, item))
            self._cond.notify()

    def _make_room(self, incoming: str) -> None:
        for i, (kind, _) in enumerate(self._items):
            if kind == FRAME:
                del self._items[i]
                self.dropped[FRAME] += 1
                return
        if incoming == FRAME:  # only map items queued: the incoming frame goes
            self.dropped[FRAME] += 1
            return
        self._items.popleft()
        self.dropped[MAP] += 1

    def get(self, timeout_s: float | None = None):
        """(kind, item), or None when closed and empty, or on timeout."""
        with self._cond:
            if not self._cond.wait_for(lambda: self._items or self._closed, timeout_s):
                return None
            if self._items:
                return self._items.popleft()
            return None

    def close(self) -> None:
        """No more items are accepted; get() returns what is queued, then None."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    def __len__(self) -> int:
        with self._cond:
            return len(self._items)
