"""Worker descriptions for /workers: every worker a tracker's pool routes to, with its own word
(capabilities from its caps queryable) and the pools' view of it (counters and circuit breaker,
from each tracker's health query). A worker that declares a token and job queryables but answers
no capabilities query (a fake, a broken one) is listed too, from the pools' view alone."""

from __future__ import annotations

import threading
import time

from hetslam.services.directory import capabilities_to_dict, query_capabilities

POOL_COUNTERS = ("sent", "ok", "wrong", "timeouts", "lost", "errors", "bad_job")


def _unknown_worker(wid: str) -> dict:
    """A /workers item for a worker seen only by the pools: no capabilities answer."""
    return {"worker_id": wid, "host": "", "pid": 0, "status": "no capabilities answer", "ops": [], "concurrency": 0,
            "queue_limit": 0, "started_at": 0.0, "devices": [], "jobs_served": 0, "failures": 0, "mean_job_ms": 0.0,
            "in_flight": 0, "rejected_busy": 0, "served_by_op": {}, "failed_by_code": {}, "schemas": {}}  # fmt: skip


def pool_views(trackers: list[dict]) -> dict[str, dict[str, dict]]:
    """Trackers' health dicts -> worker id -> tracker id -> that pool's view of the worker."""
    out: dict[str, dict[str, dict]] = {}
    for h in trackers:
        for wid, s in ((h.get("pool") or {}).get("workers") or {}).items():
            b = s.get("breaker") or {}
            out.setdefault(wid, {})[str(h.get("id", ""))] = {
                "live": bool(s.get("live")), "breaker": b.get("state", "closed"), "quarantines": b.get("quarantines", 0),
                "open_s_left": b.get("open_s_left", 0.0), "last_reason": b.get("last_reason", ""),
                **{k: int(s.get(k, 0)) for k in POOL_COUNTERS}}  # fmt: skip
    return out


def merge_workers(caps: list[dict], pools: dict[str, dict[str, dict]]) -> list[dict]:
    """Every worker that answered its capabilities or that some pool routes to (live in it), sorted
    by id; `quarantined` when a pool's breaker for it is not closed."""
    by_id = {c["worker_id"]: dict(c) for c in caps}
    for wid, views in pools.items():
        if wid not in by_id and any(v["live"] for v in views.values()):
            by_id[wid] = _unknown_worker(wid)
    for wid, item in by_id.items():
        views = pools.get(wid, {})
        item["pool"] = views
        item["quarantined"] = any(v["breaker"] != "closed" for v in views.values())
    return [by_id[w] for w in sorted(by_id)]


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
        from hetslam.services.health import query_health

        with self._lock:
            if time.monotonic() - self._at > self.cache_s:
                caps = [capabilities_to_dict(c) for c in query_capabilities(self.session, "*", self.timeout_s)]
                self._value = merge_workers(caps, pool_views(query_health(self.session, "tracker", self.timeout_s)))
                self._at = time.monotonic()
            return list(self._value)

    def restarts(self) -> dict[str, int] | None:
        """Restarts per service from a supervisor (`hetslam up`), None when none answers."""
        from hetslam.services.health import query_health

        found = query_health(self.session, "supervisor", self.timeout_s)
        if not found:
            return None
        return {name: int(s.get("restarts", 0)) for name, s in (found[0].get("services") or {}).items()}
