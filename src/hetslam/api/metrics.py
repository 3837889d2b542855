"""Prometheus text exposition (format 0.0.4) of the API's own counters, the runs and the workers."""

from __future__ import annotations

import logging
import threading
from collections import Counter

log = logging.getLogger("hetslam.api.metrics")


class RequestCounter:
    """Requests by (route template, method, status), counted by a middleware."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.counts: Counter = Counter()

    def add(self, route: str, method: str, status: int) -> None:
        with self._lock:
            self.counts[(route, method, status)] += 1

    def snapshot(self) -> dict:
        with self._lock:
            return dict(self.counts)


def _label(v) -> str:
    return str(v).replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n")


def _family(out: list[str], name: str, kind: str, help_: str, samples: list[tuple[dict, float]]) -> None:
    out.append(f"# HELP {name} {help_}")
    out.append(f"# TYPE {name} {kind}")
    for labels, value in samples:
        lab = ",".join(f'{k}="{_label(v)}"' for k, v in labels.items())
        out.append(f"{name}{{{lab}}} {value}" if lab else f"{name} {value}")


def render_metrics(app, store) -> str:
    out: list[str] = []
    reqs = app.state.request_counter.snapshot()
    _family(out, "hetslam_api_requests_total", "counter", "HTTP requests served",
            [({"route": r, "method": m, "status": s}, n) for (r, m, s), n in sorted(reqs.items())])  # fmt: skip
    _family(out, "hetslam_api_server_errors_total", "counter", "responses with status 500 or above (unhandled errors included)",
            [({}, sum(n for (_, _, s), n in reqs.items() if s >= 500))])  # fmt: skip
    cache = app.state.response_cache
    stats = cache.stats()
    _family(out, "hetslam_api_cache_hits_total", "counter", "responses served from the response cache", [({}, stats["hits"])])
    _family(out, "hetslam_api_cache_builds_total", "counter", "responses built (cache misses)", [({}, stats["builds"])])
    # the store's part changes only with a write: built once per store version
    body, _ = cache.get(("metrics", store.store_version()), lambda: (_store_metrics(store).encode(), "text/plain"))
    out.append(body.decode())
    _worker_metrics(out, app)
    return "\n".join(out) + "\n"


def _store_metrics(store) -> str:
    out: list[str] = []
    runs = store.list_runs()
    _family(out, "hetslam_runs", "gauge", "runs in the store", [({}, len(runs))])
    for name, attr, help_ in (
        ("hetslam_run_frames", "frames", "frames with a stored record"),
        ("hetslam_run_posed_frames", "posed_frames", "frames with a pose"),
        ("hetslam_run_keyframes", "keyframes", "keyframes"),
        ("hetslam_run_map_points", "map_points", "map points"),
    ):
        _family(out, name, "gauge", help_, [({"run": r.run}, getattr(r, attr)) for r in runs])
    lost = []
    for r in runs:
        st = store.status(r.run)
        if st is not None:
            lost.append(({"run": r.run}, st.frames_lost))
    _family(out, "hetslam_run_frames_lost", "gauge", "frames the tracker reported LOST", lost)
    return "\n".join(out)


def _worker_metrics(out: list[str], app) -> None:
    source = app.state.workers_source
    if source is not None:
        try:
            workers = source()
        except Exception as exc:  # metrics must not fail because one worker query did
            log.warning("workers query for metrics failed: %s", exc)
            workers = []
        _family(out, "hetslam_workers", "gauge", "reachable accel workers", [({}, len(workers))])
        for name, key, kind, help_ in (
            ("hetslam_worker_jobs_served_total", "jobs_served", "counter", "jobs a worker served"),
            ("hetslam_worker_failures_total", "failures", "counter", "error replies a worker sent"),
            ("hetslam_worker_mean_job_ms", "mean_job_ms", "gauge", "mean job time on the worker (ms)"),
            ("hetslam_worker_in_flight", "in_flight", "gauge", "jobs running or waiting on the worker"),
        ):
            _family(out, name, kind, help_, [({"worker": w["worker_id"]}, w[key]) for w in workers])
        # the trackers' pools' view (summed over trackers): checked answers and the circuit breaker
        _family(out, "hetslam_worker_quarantined", "gauge", "1 while some pool's circuit breaker for the worker is not closed",
                [({"worker": w["worker_id"]}, int(w.get("quarantined", False))) for w in workers])
        for name, key, help_ in (
            ("hetslam_worker_wrong_results_total", "wrong", "answers that failed the pool's checks"),
            ("hetslam_worker_timeouts_total", "timeouts", "jobs a pool gave up waiting for"),
            ("hetslam_worker_lost_jobs_total", "lost", "jobs that ended with no reply"),
            ("hetslam_worker_quarantines_total", "quarantines", "times a pool's circuit breaker opened"),
        ):
            _family(out, name, "counter", help_,
                    [({"worker": w["worker_id"]}, sum(v.get(key, 0) for v in w.get("pool", {}).values())) for w in workers])
