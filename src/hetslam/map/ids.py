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

    def skip_past(self, used_ids) -> None:
        """Continue after the ids of this producer already in use, e.g. those of a loaded map."""
        mine = [i & ((1 << PRODUCER_BITS) - 1) for i in used_ids if i >= 0 and i >> PRODUCER_BITS == self.producer]
        if mine:
            self._counter = itertools.count(max(mine) + 1)


TRACKER, MAPPER, LOOP = 0, 1, 2
