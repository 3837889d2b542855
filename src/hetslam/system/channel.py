"""The message channel between tracker and mapper in one process (the services carry the same
messages on Zenoh)."""

from __future__ import annotations

import queue


class InMemoryChannel:
    """FIFO of messages between two components of one process (thread-safe)."""

    def __init__(self) -> None:
        self._q: queue.Queue = queue.Queue()

    def send(self, msg: object) -> None:
        self._q.put(msg)

    def drain(self) -> list[object]:
        out = []
        while True:
            try:
                out.append(self._q.get_nowait())
            except queue.Empty:
                return out

    def empty(self) -> bool:
        return self._q.empty()
