"""Response bodies cached by what they were built from, built once however many ask at once.

A body (a map as JSON or PLY, a trajectory, the run list) is a function of the store's records of a
run; the store moves a run's updated_at (and map_seq) with every write (SqliteStore.run_version), so
a key of (request path and query, that version) is fresh by construction: a write makes the next
request build again, and nothing else expires. Concurrent requests for one missing key wait for one
build (a lock per key) instead of each querying SQLite and serializing the same thousands of points.
Bounded by entries and bytes, least recently used first out.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable

DEFAULT_MAX_ENTRIES = 256
DEFAULT_MAX_BYTES = 64 * 1024 * 1024


class ResponseCache:
    def __init__(self, max_entries: int = DEFAULT_MAX_ENTRIES, max_bytes: int = DEFAULT_MAX_BYTES):
        self.max_entries, self.max_bytes = max_entries, max_bytes
        self._lock = threading.Lock()
        self._entries: OrderedDict[Hashable, tuple[bytes, str]] = OrderedDict()
        self._building: dict[Hashable, threading.Lock] = {}
        self._bytes = 0
        self.hits = self.builds = 0

    def get(self, key: Hashable, build: Callable[[], tuple[bytes, str]]) -> tuple[bytes, str]:
        """-> (body, media type) for key; build() -> the same, called once per key while it is cached."""
        with self._lock:
            found = self._entries.get(key)
            if found is not None:
                self._entries.move_to_end(key)
                self.hits += 1
                return found
            key_lock = self._building.setdefault(key, threading.Lock())
        with key_lock:  # one build per key; the others wait for it and then find it
            with self._lock:
                found = self._entries.get(key)
                if found is not None:
                    self.hits += 1
                    return found
            try:
                value = build()
            finally:  # a failed build (a store error) leaves no lock behind
                with self._lock:
                    self._building.pop(key, None)
            with self._lock:
                self.builds += 1
                self._put(key, value)
            return value

    def _put(self, key: Hashable, value: tuple[bytes, str]) -> None:
        size = len(value[0])
        if size > self.max_bytes:
            return  # served, not kept
        self._entries[key] = value
        self._bytes += size
        while len(self._entries) > self.max_entries or self._bytes > self.max_bytes:
            _, (body, _) = self._entries.popitem(last=False)
            self._bytes -= len(body)

    def stats(self) -> dict:
        with self._lock:
            return {"entries": len(self._entries), "bytes": self._bytes, "hits": self.hits, "builds": self.builds}
