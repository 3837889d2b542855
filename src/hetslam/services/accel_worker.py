"""The accelerator worker: a stateless process that serves normalize / ransac_hf / orb_extract jobs
over Zenoh.

Start-up order: queryables first (jobs per op, capabilities), then one liveliness token
per device — a pool that sees a token can send at once. Zenoh runs query callbacks one at a time,
on its network thread here, so the callback only admits a job; a bounded thread pool decodes, runs
it and replies.
A job comes packed (AccelJob v2: its arrays are read as views of the payload, no copy) or plain
(v1, older pools) and is answered in the same version. The reply goes out, then the query is ended
at once (its final message), and only then are counters and logs updated: the pool's get returns
on the reply, and nothing after it is on the job's path.
Stop (SIGTERM): tokens go first (pools stop routing here), in-flight jobs finish and reply, then
the queryables and the session close.

    python services/accel-worker/worker.py --config services/accel-worker/config.yaml
    python -m hetslam.services.accel_worker --connect tcp/127.0.0.1:7447 --backends numpy
"""

from __future__ import annotations

import argparse
import logging
import os
import socket
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from hetslam.transport import accel_messages as am
from hetslam.transport import codec, keys
from hetslam.transport.errors import ServiceConfigError, WireError
from hetslam.services.logs import log_event, setup_json_logging
from hetslam.transport.proto_gen import accel_pb2
from hetslam.transport.session import DEFAULT_ROUTER, open_session

ENV_PREFIX = "HETSLAM_WORKER_"
# A job's failure classes: which AccelError code each exception becomes.
RETRYABLE_CODES = ("BUSY", "INTERNAL", "SHUTTING_DOWN", "WRONG_VERSION")


class WorkerConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    worker_id: str = Field("", description="key segment naming this worker; default <host>-<pid>")
    mode: Literal["client", "peer"] = "client"
    connect: list[str] = Field(default_factory=lambda: [DEFAULT_ROUTER])
    listen: list[str] = Field(default_factory=list)
    backends: list[str] = Field(default_factory=list, description="backends to serve; empty = every backend with a device")
    devices: list[str] = Field(default_factory=list, description="device names to serve; empty = all the backends find")
    concurrency: int = Field(1, ge=1, le=64, description="executor threads")
    queue_limit: int = Field(8, ge=1, description="jobs admitted at once (running + waiting); more get BUSY")
    log_level: str = "INFO"
    secrets: str | None = Field(None, description="a secure topology's certificates folder (default $HETSLAM_SECRETS): join as this role over mutual TLS")


class _WrongOp(Exception):
    code = "WRONG_OP"


@dataclass
class ServedDevice:
    caps: object  # hetslam.accel.DeviceCapabilities
    slug: str


@dataclass
class JobCounters:
    served: int = 0
    failed: int = 0
    total_ms: float = 0.0
    in_flight: int = 0
    rejected_busy: int = 0
    served_by_op: dict = field(default_factory=dict)
    failed_by_code: dict = field(default_factory=dict)
    served_shm: int = 0  # jobs whose payload came in Zenoh shared memory


def discover_devices(backends: list[str], names: list[str]) -> list[ServedDevice]:
    """The devices this worker serves, GPUs and FPGAs first (a job without a preference runs on the
    first), numpy last. Slugs number devices per type: cpu0, cpu1, gpu0, ..."""
    from hetslam.accel import BACKENDS, list_devices

    unknown = [b for b in backends if b not in BACKENDS]
    if unknown:
        raise ServiceConfigError(f"unknown backends {unknown}; known: {', '.join(BACKENDS)}")
    found = list_devices(tuple(backends) if backends else BACKENDS)
    if names:
        missing = [n for n in names if n not in {d.name for d in found}]
        if missing:
            raise ServiceConfigError(f"devices {missing} not found; found: {[d.name for d in found]}")
        found = [d for d in found if d.name in names]
    if not found:
        raise ServiceConfigError(f"no accelerator device found for backends {backends or list(BACKENDS)}")
    rank = {"gpu": 0, "fpga": 1, "cpu": 2}
    found.sort(key=lambda d: (rank.get(d.type, 3), d.backend == "numpy"))
    per_type: dict[str, int] = {}
    served = []
    for d in found:
        n = per_type.get(d.type, 0)
        per_type[d.type] = n + 1
        served.append(ServedDevice(d, keys.check_segment("device", f"{d.type}{n}")))
    return served


class AccelWorker:
    """Serves jobs until stop(). Thread-safe counters; replies always from executor threads."""

    def __init__(self, config: WorkerConfig, logger: logging.Logger | None = None):
        self.config = config
        self.worker_id = keys.check_segment("worker id", config.worker_id or f"{socket.gethostname()}-{os.getpid()}")
        self.log = logger or logging.getLogger("hetslam.accel-worker")
        self.devices = discover_devices(config.backends, config.devices)
        self.ops = sorted({op for d in self.devices for op in d.caps.jobs} & set(keys.OPS))
        self._op_of_key = {keys.job(self.worker_id, op): op for op in self.ops}
        self.started_at = time.time()
        self.status = "starting"
        self._counters = JobCounters()
        self._lock = threading.Lock()
        self._executor = ThreadPoolExecutor(max_workers=config.concurrency, thread_name_prefix="accel-job")
        self._session = None
        self._queryables = []
        self._tokens = []

    # -- lifecycle ----------------------------------------------------------------------------
    def start(self) -> None:
        from zenoh.handlers import Callback

        self._session = open_session(self.config.mode, self.config.connect, self.config.listen, role="worker",
                                     secrets=self.config.secrets)  # fmt: skip
        # Job callbacks run directly on Zenoh's network thread (indirect=False; zenoh-python's default
        # hands each query to a Python thread of its own first): _on_job only counts and submits, so
        # the job reaches an executor thread with one thread hand-off instead of two.
        for op in self.ops:
            on_job = Callback(self._on_job, indirect=False)
            self._queryables.append(self._session.declare_queryable(keys.job(self.worker_id, op), on_job))
        self._queryables.append(self._session.declare_queryable(keys.caps(self.worker_id), self._on_caps))
        # tokens after the queryables: a token means "you can send jobs here now"
        for d in self.devices:
            self._tokens.append(self._session.liveliness().declare_token(keys.worker_token(d.caps.backend, self.worker_id, d.slug)))
        self.status = "serving"
        log_event(self.log, "ready", worker_id=self.worker_id, ops=self.ops, connect=self.config.connect,
                  devices=[f"{d.caps.backend}:{d.caps.name}:{d.slug}" for d in self.devices],
                  concurrency=self.config.concurrency, queue_limit=self.config.queue_limit)  # fmt: skip

    def stop(self, reason: str = "stop") -> None:
        if self.status == "stopped":
            return
        self.status = "stopping"
        log_event(self.log, "stopping", worker_id=self.worker_id, reason=reason)
        for tok in self._tokens:
            tok.undeclare()
        self._tokens.clear()
        self._executor.shutdown(wait=True)  # in-flight jobs reply before the session goes
        for q in self._queryables:
            q.undeclare()
        self._queryables.clear()
        if self._session is not None:
            self._session.close()
        self.status = "stopped"
        log_event(self.log, "stopped", worker_id=self.worker_id, **self.stats_dict())

    # -- statistics ---------------------------------------------------------------------------
    def stats_dict(self) -> dict:
        with self._lock:
            c = self._counters
            return {
                "served": c.served, "failed": c.failed, "in_flight": c.in_flight, "rejected_busy": c.rejected_busy,
                "mean_job_ms": c.total_ms / c.served if c.served else 0.0,
                "served_by_op": dict(c.served_by_op), "failed_by_code": dict(c.failed_by_code), "served_shm": c.served_shm,
            }  # fmt: skip

    def capabilities(self) -> accel_pb2.WorkerCapabilities:
        s = self.stats_dict()
        msg = accel_pb2.WorkerCapabilities(
            worker_id=self.worker_id, host=socket.gethostname(), pid=os.getpid(), ops=self.ops,
            concurrency=self.config.concurrency, queue_limit=self.config.queue_limit, started_at=self.started_at,
            status=self.status,
            stats=accel_pb2.WorkerStats(served=s["served"], failed=s["failed"], mean_job_ms=s["mean_job_ms"],
                                        in_flight=s["in_flight"], rejected_busy=s["rejected_busy"],
                                        served_by_op=s["served_by_op"], failed_by_code=s["failed_by_code"],
                                        served_shm=s["served_shm"]),
        )  # fmt: skip
        msg.devices.extend(am.device_to_proto(d.caps, d.slug) for d in self.devices)
        for t in (accel_pb2.AccelError, accel_pb2.WorkerCapabilities):
            msg.schemas[t.DESCRIPTOR.name] = codec.schema_of(t)
        for t in (accel_pb2.AccelJob, accel_pb2.AccelResult):  # packed first (what it prefers), then plain
            name = t.DESCRIPTOR.full_name
            msg.schemas[t.DESCRIPTOR.name] = f"{name}/v{am.PACKED_VERSION} {name}/v{am.PLAIN_VERSION}"
        return msg

    # -- queries ------------------------------------------------------------------------------
    def _on_caps(self, query) -> None:
        payload, encoding = codec.encode(self.capabilities())
        query.reply(query.key_expr, payload, encoding=encoding)

    def _fail(self, query, code: str, message: str, job_id: str = "") -> None:
        with self._lock:
            self._counters.failed += 1
            self._counters.failed_by_code[code] = self._counters.failed_by_code.get(code, 0) + 1
        log_event(self.log, "job rejected", logging.WARNING, worker_id=self.worker_id, code=code, job_id=job_id,
                  key=str(query.key_expr), error=message)  # fmt: skip
        payload, encoding = codec.encode(am.error_to_proto(code, message, job_id, self.worker_id))
        query.reply_err(payload, encoding=encoding)

    def _on_job(self, query) -> None:
        """Runs on Zenoh's network thread (a direct callback, see start()): admit and hand over, no
        decoding; a job that is not admitted is decoded here only to name its job id in the error."""
        if self.status != "serving":
            self._reject(query, "SHUTTING_DOWN", f"worker {self.worker_id} is {self.status}")
            return
        with self._lock:
            admitted = self._counters.in_flight < self.config.queue_limit
            if admitted:
                self._counters.in_flight += 1
            else:
                self._counters.rejected_busy += 1
        if not admitted:
            self._reject(query, "BUSY", f"worker {self.worker_id} has {self.config.queue_limit} jobs in flight")
            return
        try:
            self._executor.submit(self._serve, query)
        except RuntimeError:  # executor shut down between the status check and here
            with self._lock:
                self._counters.in_flight -= 1
            self._reject(query, "SHUTTING_DOWN", f"worker {self.worker_id} is stopping")

    def _reject(self, query, code: str, message: str) -> None:
        try:
            job_id = am.unpack_job(query.payload, query.encoding)[0].job_id
        except WireError:
            job_id = ""
        self._fail(query, code, message, job_id)

    def _serve(self, query) -> None:
        """On an executor thread: decode and check the job, then run it (its in_flight is counted)."""
        job_id = ""
        try:
            key = str(query.key_expr)
            op = self._op_of_key.get(key) or keys.parse_job_key(key)[1]
            payload = query.payload
            msg, job, version = am.unpack_job(payload, query.encoding)
            job_id = msg.job_id
            if am.job_op(msg) != op:
                raise _WrongOp(f"job is {am.job_op(msg)} but was sent to the {op} key")
        except (WireError, _WrongOp) as exc:
            with self._lock:
                self._counters.in_flight -= 1
            self._fail(query, getattr(exc, "code", "WRONG_OP"), str(exc), job_id)
            query.drop()
            return
        self._run(query, job_id, op, job, msg.device_type, msg.backend, version, _in_shared_memory(payload))

    def pick_device(self, device_type: str = "", backend: str = "", op: str = "") -> ServedDevice:
        """Among the devices that serve `op` (all when op is ""): the first matching both
        preferences, else one matching either, else the first."""
        serving = [d for d in self.devices if not op or op in d.caps.jobs] or self.devices
        for want in ((device_type, backend), (device_type, ""), ("", backend)):
            for d in serving:
                if (not want[0] or d.caps.type == want[0]) and (not want[1] or d.caps.backend == want[1]):
                    return d
        return serving[0]

    def _run(self, query, job_id: str, op: str, job, device_type: str, backend: str, version: int, shm: bool) -> None:
        from hetslam.accel import AccelJobError, run_job

        dropped = False
        try:
            dev = self.pick_device(device_type, backend, op)
            t0 = time.perf_counter()
            try:
                result = run_job(job, backend=dev.caps.backend, device=dev.caps.name)
            except AccelJobError as exc:
                self._fail(query, "BAD_JOB", str(exc), job_id)
                return
            except Exception as exc:  # a backend/driver failure: the pool retries elsewhere
                self.log.exception("backend failure")
                self._fail(query, "INTERNAL", f"{dev.caps.backend}:{dev.caps.name} failed: {type(exc).__name__}: {exc}", job_id)
                return
            ms = (time.perf_counter() - t0) * 1e3
            payload, encoding = am.pack_result(result, job_id, self.worker_id, f"{dev.caps.backend}:{dev.caps.name}", ms, version)
            query.reply(query.key_expr, payload, encoding=encoding)
            query.drop()  # ends the query now: its final message follows the reply, before any bookkeeping
            dropped = True
            with self._lock:
                c = self._counters
                c.served += 1
                c.total_ms += ms
                c.served_by_op[op] = c.served_by_op.get(op, 0) + 1
                c.served_shm += shm
            log_event(self.log, "job served", logging.DEBUG, job_id=job_id, op=op, device=dev.slug, ms=round(ms, 3))
        finally:
            with self._lock:
                self._counters.in_flight -= 1
            if not dropped:
                query.drop()  # ends the query: the sender's get returns now, not at its timeout


def _in_shared_memory(payload) -> bool:
    """Whether a payload came in Zenoh shared memory (same host, SHM enabled on every hop)."""
    as_shm = getattr(payload, "as_shm", None)  # zenoh's unstable API: absent -> we cannot tell
    try:
        return as_shm is not None and as_shm() is not None
    except Exception:  # noqa: BLE001 - an unstable API failing must not fail the job
        return False


# -- process entry -----------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="accel-worker", description="hetslam accelerator worker (normalize, ransac_hf, orb_extract over Zenoh)")
    p.add_argument("--config", help="YAML config file (overridden by HETSLAM_WORKER_* env, overridden by these flags)")
    p.add_argument("--worker-id")
    p.add_argument("--mode", choices=["client", "peer"])
    p.add_argument("--connect", action="append", help="Zenoh endpoint, e.g. tcp/127.0.0.1:7447 (repeatable)")
    p.add_argument("--listen", action="append")
    p.add_argument("--backends", help="comma-separated: numpy,opencl,cuda,fpga (default: all with a device)")
    p.add_argument("--devices", help="comma-separated device names")
    p.add_argument("--concurrency", type=int)
    p.add_argument("--queue-limit", type=int)
    p.add_argument("--log-level")
    p.add_argument("--secrets", help="a secure topology's certificates (default $HETSLAM_SECRETS): join as the worker role")
    p.add_argument("--check-health", action="store_true",
                   help="ask the worker named by --worker-id for its capabilities; exit 0 if it is serving")  # fmt: skip
    return p


def config_from_args(args: argparse.Namespace, environ=None) -> WorkerConfig:
    from hetslam.services.config import load_config

    def split(v):
        return None if v is None else [s.strip() for s in v.split(",") if s.strip()]

    cli = {"worker_id": args.worker_id, "mode": args.mode, "connect": args.connect, "listen": args.listen,
           "backends": split(args.backends), "devices": split(args.devices), "concurrency": args.concurrency,
           "queue_limit": args.queue_limit, "log_level": args.log_level, "secrets": args.secrets}  # fmt: skip
    return load_config(WorkerConfig, args.config, ENV_PREFIX, cli, environ)


def check_health(config: WorkerConfig, timeout_s: float = 3.0) -> int:
    from hetslam.services.directory import query_capabilities

    if not config.worker_id:
        raise ServiceConfigError("--check-health needs --worker-id (or worker_id in the config)")
    session = open_session("client", config.connect, role="worker", secrets=config.secrets)
    try:
        caps = query_capabilities(session, config.worker_id, timeout_s)
    finally:
        session.close()
    status = caps[0].status if caps else "unreachable"
    print(f"{config.worker_id}: {status}")
    return 0 if status == "serving" else 1


def main(argv: list[str] | None = None) -> int:
    from hetslam.services.process import StopSignal

    args = build_parser().parse_args(argv)
    try:
        config = config_from_args(args)
        if args.check_health:
            return check_health(config)
        log = setup_json_logging("accel-worker", config.log_level)
        stop = StopSignal()
        worker = AccelWorker(config, log)
        worker.start()
    except ServiceConfigError as exc:
        print(f"accel-worker: error: {exc}", file=sys.stderr)
        return 2
    try:
        stop.wait()
    finally:
        worker.stop(stop.received or "exit")
    return 0


if __name__ == "__main__":
    sys.exit(main())
