"""Identifiers partitioned by producer, so the tracker's and the mapper's new ids never collide."""

from __future__ import annotations

import itertools

PRODUCER_BITS = 40  # ids are producer << 40 | counter


class IdAllocator:
    """Hands out increasing ids tagged with a producer number (0 = tracker, 1 = mapper, 2 = loop closer)."""

    def __init__(self, producer: int) -> None:
        self.producer = producer
        self._counter = itertools.count()

    def next(self) -> int:
        return (self.producer << PRODUCER_BITS) | next(self._counter)

    def skip_past(self, used_id: int) -> None:
        """Continue after an id already in use (of this producer), e.g. from a loaded map."""
        if used_id >= 0 and used_id >> PRODUCER_BITS == self.producer:
            self._counter = itertools.count((used_id & ((1 << PRODUCER_BITS) - 1)) + 1)


TRACKER, MAPPER, LOOP = 0, 1, 2
