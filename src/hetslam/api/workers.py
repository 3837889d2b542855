"""Worker descriptions for /workers, asked over Zenoh from the workers' caps queryables."""

from __future__ import annotations

import threading
import time

from hetslam.services.directory import capabilities_to_dict, query_capabilities


class ZenohWorkers:
    """Callable -> list of worker dicts. Answers are cached for cache_s so a burst of requests
    (a dashboard, /metrics scrapes) does not become a burst of queries."""

    def __init__(self, session, timeout_s: float = 1.0, cache_s: float = 0.5):
        self.session = session
        self.timeout_s = timeout_s
        self.cache_s = cache_s
        self._lock = threading.Lock()
        self._at = -1e9
        self._value: list[dict] = []

    def __call__(self) -> list[dict]:
        with self._lock:
            if time.monotonic() - self._at > self.cache_s:
                self._value = [capabilities_to_dict(c) for c in query_capabilities(self.session, "*", self.timeout_s)]
                self._at = time.monotonic()
            return list(self._value)
