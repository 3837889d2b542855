"""Worker-pool client: run accel jobs on remote workers, one worker per job, with retry and a
local fallback. `WorkerPool.run_job(job)` has the signature of hetslam.accel.run_job, so the
tracker takes either.

Discovery: a liveliness subscriber with history on hetslam/accel/workers/** keeps the set of live
workers and their devices (one token per device; a worker is gone when its last token is).
Routing: Zenoh delivers a query on a key several queryables match to every one of them, so each job goes
to one worker's own key hetslam/accel/jobs/<worker-id>/<op>. The worker is the one that has the
preferred device type/backend (if any does), then one that has not failed in the last
suspect_s seconds (a hung worker keeps its token until the lease ends), then the fewest jobs in
flight from this pool, then the fewest jobs sent (so sequential jobs alternate).
Failure: zero replies (the worker died mid-job or is not routable yet), a Zenoh timeout, or a
retryable error reply (BUSY, INTERNAL, SHUTTING_DOWN, WRONG_VERSION) -> the next worker, up to
max_attempts; with no worker left the job runs in-process (numpy) unless fallback is off.
A BAD_JOB reply raises AccelJobError at once: every worker validates the same way.
Checks (docs/protocol.md, "Checked workers"): every result is checked against its job on this host
before it is used (accel/result_checks.py: the best models re-scored, a few iterations re-fitted,
ORB keypoints' counts and bounds; what needs no result, the job's validation and the iterations
drawn for re-fitting, is done once per job while the first worker computes); a wrong answer, a timeout, a lost job or an undecodable reply
opens the worker's circuit breaker (services/breaker.py): it gets no job until its backoff has
passed, then one probe; its job goes to the next worker or to the local fallback.

The path of a job (docs/protocol.md, "Accelerator jobs"): the job is packed once (AccelJob v2, its
arrays copied once into one buffer; a KITTI frame's 450 kB go through Zenoh's shared memory on one
host), sent with consolidation NONE so the reply is handed over the moment it arrives (Zenoh's
default holds replies until the query's final message), and its result arrays are views of one
copy of the reply. A v1-only worker answers WRONG_VERSION: the next worker is tried.
"""

from __future__ import annotations

import itertools
import logging
import threading
import time
from dataclasses import asdict, dataclass, field

from hetslam.accel import AccelJobError
from hetslam.accel.errors import AccelResultError
from hetslam.accel.result_checks import prepare_check
from hetslam.transport import accel_messages as am
from hetslam.transport import codec, keys
from hetslam.transport.errors import BadKeyError, WireError, WorkerPoolError
from hetslam.transport.proto_gen import accel_pb2
from hetslam.services.accel_worker import RETRYABLE_CODES
from hetslam.services.breaker import CircuitBreaker

log = logging.getLogger("hetslam.services.pool")


@dataclass
class WorkerLoad:
    """This pool's view of one worker."""

    sent: int = 0
    ok: int = 0
    bad_job: int = 0  # BAD_JOB replies (the job's fault, not the worker's)
    lost: int = 0  # zero replies: died mid-job or no route
    timeouts: int = 0
    errors: int = 0  # retryable error replies and undecodable replies
    wrong: int = 0  # results that failed the checks (accel/result_checks.py)
    in_flight: int = 0
    total_ms: float = 0.0  # round trips of ok jobs
    suspect_until: float = 0.0  # monotonic time; after a loss or timeout, others are preferred until then
    breaker: CircuitBreaker = field(default_factory=CircuitBreaker)

    @property
    def mean_ms(self) -> float:
        return self.total_ms / self.ok if self.ok else 0.0


@dataclass
class _Worker:
    worker_id: str
    devices: dict  # slug -> backend
    load: WorkerLoad
    job_keys: dict = field(default_factory=dict)  # op -> its job key, made once

    def job_key(self, op: str) -> str:
        key = self.job_keys.get(op)
        if key is None:
            key = self.job_keys[op] = keys.job(self.worker_id, op)
        return key

    def device_types(self) -> set[str]:
        return {slug.rstrip("0123456789") for slug in self.devices}

    def backends(self) -> set[str]:
        return set(self.devices.values())


class _LazyCheck:
    """A job's result check (accel/result_checks.py), prepared at most once per job: the part that
    needs no result runs in prepare(), which the pool calls once its query is out, so that it
    overlaps the worker's work; check() finishes on a result. A job the check's validation refuses
    (an AccelJobError) has that error kept and raised by check(), as a one-part check raised it."""

    __slots__ = ("_job", "_prepared", "_error")

    def __init__(self, job):
        self._job, self._prepared, self._error = job, None, None

    def prepare(self) -> None:
        if self._prepared is None and self._error is None:
            try:
                self._prepared = prepare_check(self._job)
            except (AccelResultError, AccelJobError) as exc:
                self._error = exc

    def check(self, result) -> None:
        self.prepare()
        if self._error is not None:
            raise self._error
        self._prepared.check(result)


class WorkerPool:
    def __init__(
        self,
        session,
        timeout_s: float = 5.0,
        max_attempts: int = 3,
        device_type: str = "",
        backend: str = "",
        fallback: bool = True,
        fallback_backend: str = "numpy",
        suspect_s: float = 10.0,
        check_results: bool = True,
        breaker_base_s: float = 2.0,
        breaker_max_s: float = 120.0,
    ):
        import zenoh

        self._session = session
        self.timeout_s = timeout_s
        self.max_attempts = max_attempts
        self.device_type = device_type
        self.backend = backend
        self.fallback = fallback
        self.fallback_backend = fallback_backend
        self.suspect_s = suspect_s
        self.check_results = check_results
        self._breaker = (breaker_base_s, breaker_max_s)
        self._lock = threading.Lock()
        self._changed = threading.Condition(self._lock)
        self._workers: dict[str, _Worker] = {}
        self._loads: dict[str, WorkerLoad] = {}  # kept after a worker leaves, for statistics
        self.local_fallbacks = 0
        self.retries = 0
        self._ids = itertools.count()
        self._closed = False
        self._zenoh = zenoh
        self._no_consolidation = zenoh.ConsolidationMode.NONE
        self._sub = session.liveliness().declare_subscriber(keys.WORKER_TOKENS, self._on_token, history=True)

    # -- discovery ----------------------------------------------------------------------------
    def _on_token(self, sample) -> None:
        try:
            backend, wid, slug = keys.parse_worker_token(sample.key_expr)
        except BadKeyError as exc:
            log.warning("ignoring liveliness token: %s", exc)
            return
        with self._changed:
            if sample.kind == self._zenoh.SampleKind.PUT:
                load = self._loads.get(wid)
                if load is None:
                    load = self._loads[wid] = WorkerLoad(breaker=CircuitBreaker(*self._breaker))
                elif wid not in self._workers:
                    load.breaker.came_back()  # a restarted worker: probe it at once
                w = self._workers.setdefault(wid, _Worker(wid, {}, load))
                w.devices[slug] = backend
            else:
                w = self._workers.get(wid)
                if w is not None:
                    w.devices.pop(slug, None)
                    if not w.devices:
                        del self._workers[wid]
            self._changed.notify_all()

    def workers(self) -> dict[str, dict]:
        """Live workers: id -> {device slug: backend}."""
        with self._lock:
            return {wid: dict(w.devices) for wid, w in self._workers.items()}

    def wait_for_workers(self, n: int = 1, timeout_s: float = 10.0) -> int:
        """Block until at least n workers are live (or timeout); -> how many are."""
        deadline = time.monotonic() + timeout_s
        with self._changed:
            while len(self._workers) < n:
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self._changed.wait(left)
            return len(self._workers)

    # -- routing ------------------------------------------------------------------------------
    def _choose(self, exclude: set[str], device_type: str, backend: str) -> _Worker | None:
        with self._lock:
            now = time.monotonic()
            # quarantined workers (breaker open, or half-open with its probe out) get nothing
            live = [w for wid, w in self._workers.items() if wid not in exclude and w.load.breaker.allows(now)]
            if not live:
                return None

            def rank(w: _Worker):
                miss = (bool(device_type) and device_type not in w.device_types()) + (bool(backend) and backend not in w.backends())
                return (miss, w.load.suspect_until > now, w.load.in_flight, w.load.sent, w.worker_id)

            best = min(live, key=rank)
            best.load.in_flight += 1
            best.load.sent += 1
            best.load.breaker.begin()
            return best

    def run_job(self, job, backend: str | None = None, device: str | None = None):
        """Run a NormalizeJob, RansacJob or OrbJob on one worker; -> NormalizeResult | RansacResult | OrbResult.

        backend / device: preferences passed to the worker ("cpu" | "gpu" | "fpga" may be given as
        device to pick a device type); they never exclude a worker.
        """
        if self._closed:
            raise WorkerPoolError("worker pool is closed")
        op = am.job_op(job)
        job_id = f"{id(self):x}-{next(self._ids)}"
        device_type = device if device in ("cpu", "gpu", "fpga") else self.device_type
        want_backend = backend or self.backend
        payload, encoding = am.pack_job(job, job_id=job_id, device_type=device_type, backend=want_backend)
        tried: set[str] = set()
        check = _LazyCheck(job) if self.check_results else None  # made once, while the first worker computes
        for attempt in range(self.max_attempts):
            w = self._choose(tried, device_type, want_backend)
            if w is None:
                break
            tried.add(w.worker_id)
            if attempt:
                with self._lock:
                    self.retries += 1
            result = self._attempt(w, op, job_id, payload, encoding, check)
            if result is not None:
                return result
        if not self.fallback:
            raise WorkerPoolError(f"{op} job {job_id}: no worker served it (tried {sorted(tried) or 'none: no live worker'})")
        from hetslam.accel import run_job

        with self._lock:
            self.local_fallbacks += 1
        log.info("%s job %s runs in-process (%s): tried workers %s", op, job_id, self.fallback_backend, sorted(tried))
        return run_job(job, backend=self.fallback_backend)

    def _attempt(self, w: _Worker, op: str, job_id: str, payload: bytes, encoding: str, check: "_LazyCheck | None" = None):
        """One try on one worker: the result (checked by `check`, when given), or None when the next
        worker should try."""
        load = w.load
        t0 = time.perf_counter()
        outcome = "lost"
        reason = ""
        try:
            replies = self._session.get(w.job_key(op), payload=payload, encoding=encoding, timeout=self.timeout_s,
                                        consolidation=self._no_consolidation)  # fmt: skip
            if check is not None:
                check.prepare()  # the query is out: this overlaps the worker's computing and the network
            for reply in replies:
                ok = reply.ok
                if ok is not None:
                    try:
                        _, result = am.unpack_result(ok.payload, ok.encoding)
                    except WireError as exc:
                        log.warning("worker %s sent an undecodable result for %s: %s", w.worker_id, job_id, exc)
                        outcome = "undecodable"
                        continue
                    if check is not None:
                        try:
                            check.check(result)
                        except (AccelResultError, AccelJobError) as exc:
                            log.warning("worker %s answered %s job %s wrong: %s", w.worker_id, op, job_id, exc)
                            outcome, reason = "wrong", str(exc)
                            continue
                    outcome = "ok"
                    return result
                outcome, exc = self._on_error_reply(w, job_id, reply.err)
                if exc is not None:
                    raise exc
            return None
        finally:
            ms = (time.perf_counter() - t0) * 1e3
            backoff = None
            with self._lock:
                load.in_flight -= 1
                if outcome in ("lost", "timeout", "error", "undecodable", "wrong"):
                    load.suspect_until = time.monotonic() + self.suspect_s
                if outcome == "ok":
                    load.ok += 1
                    load.total_ms += ms
                    load.breaker.success()
                elif outcome == "bad_job":
                    load.bad_job += 1
                elif outcome == "timeout":
                    load.timeouts += 1
                elif outcome == "lost":
                    load.lost += 1
                elif outcome == "wrong":
                    load.wrong += 1
                else:
                    load.errors += 1
                if outcome in ("lost", "timeout", "undecodable", "wrong"):  # wrong or late: quarantined
                    backoff = load.breaker.failure(time.monotonic(), f"{outcome}: {reason}" if reason else outcome)
                elif outcome != "ok":
                    load.breaker.neutral()
            if outcome in ("lost", "timeout", "error", "undecodable", "wrong"):
                log.warning("%s job %s on worker %s: %s after %.1f ms, trying another%s", op, job_id, w.worker_id, outcome,
                            ms, "" if backoff is None else f"; quarantined for {backoff:.0f} s")  # fmt: skip

    @staticmethod
    def _on_error_reply(w: _Worker, job_id: str, err) -> tuple[str, Exception | None]:
        """-> (outcome, exception to raise or None to try the next worker)."""
        try:
            e = codec.decode(err.payload, err.encoding, accel_pb2.AccelError)
        except WireError:
            # not a worker's AccelError: Zenoh's own error reply, i.e. the query timed out
            text = err.payload.to_string() if err.payload is not None else ""
            return ("timeout" if "timeout" in text.lower() else "error"), None
        code = am.error_code_name(e)
        if code == "BAD_JOB":
            return "bad_job", AccelJobError(f"worker {w.worker_id}: {e.message}")
        if code in RETRYABLE_CODES:
            log.warning("worker %s answered %s for job %s: %s", w.worker_id, code, job_id, e.message)
            return "error", None
        return "error", WireError(f"worker {w.worker_id} refused job {job_id} ({code}): {e.message}")

    # -- statistics ---------------------------------------------------------------------------
    def stats(self) -> dict:
        with self._lock:
            now = time.monotonic()

            def view(wid: str, load: WorkerLoad) -> dict:
                d = asdict(load)
                d["suspect"] = d.pop("suspect_until") > now
                d["breaker"] = load.breaker.view(now)
                return dict(d, mean_ms=load.mean_ms, live=wid in self._workers)

            return {
                "workers": {wid: view(wid, load) for wid, load in self._loads.items()},
                "local_fallbacks": self.local_fallbacks,
                "retries": self.retries,
            }

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._sub.undeclare()

    def __enter__(self) -> "WorkerPool":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
