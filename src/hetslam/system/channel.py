"""The message channel between tracker and mapper. In one process: a queue; as services: Zenoh."""

from __future__ import annotations

import queue
from typing import Protocol


class Channel(Protocol):
    def send(self, msg: object) -> None: ...

    def receive(self, timeout: float | None = None) -> object | None: ...

    def drain(self) -> list[object]: ...


class InMemoryChannel:
    """FIFO of messages between two components of one process (thread-safe)."""

    def __init__(self) -> None:
        self._q: queue.Queue = queue.Queue()

    def send(self, msg: object) -> None:
        self._q.put(msg)

    def receive(self, timeout: float | None = None) -> object | None:
        try:
            return self._q.get(timeout=timeout)
        except queue.Empty:
            return None

    def drain(self) -> list[object]:
        out = []
        while True:
            try:
                out.append(self._q.get_nowait())
            except queue.Empty:
                return out

    def empty(self) -> bool:
        return self._q.empty()
