"""Asking workers what they are: capabilities and statistics from their caps queryables."""

from __future__ import annotations

import logging

from hetslam.transport import codec, keys
from hetslam.transport.errors import WireError
from hetslam.transport.proto_gen import accel_pb2

log = logging.getLogger("hetslam.services.directory")


def query_capabilities(session, worker_id: str = "*", timeout_s: float = 2.0) -> list[accel_pb2.WorkerCapabilities]:
    """Capabilities of one worker, or of every reachable worker (worker_id "*"), sorted by id.
    A reply that does not decode is logged and skipped: one bad worker does not hide the others."""
    import zenoh

    key = keys.ALL_CAPS if worker_id == "*" else keys.caps(worker_id)
    out = []
    replies = session.get(key, target=zenoh.QueryTarget.ALL, consolidation=zenoh.ConsolidationMode.NONE, timeout=timeout_s)
    for reply in replies:
        if reply.ok is None:
            log.warning("caps query error reply: %s", reply.err.payload.to_string() if reply.err else "?")
            continue
        try:
            out.append(codec.decode(reply.ok.payload, reply.ok.encoding, accel_pb2.WorkerCapabilities))
        except WireError as exc:
            log.warning("undecodable capabilities from %s: %s", reply.ok.key_expr, exc)
    return sorted(out, key=lambda c: c.worker_id)


def capabilities_to_dict(caps: accel_pb2.WorkerCapabilities) -> dict:
    """JSON-ready view (the REST API's /workers item)."""
    s = caps.stats
    return {
        "worker_id": caps.worker_id,
        "host": caps.host,
        "pid": caps.pid,
        "status": caps.status,
        "ops": list(caps.ops),
        "concurrency": caps.concurrency,
        "queue_limit": caps.queue_limit,
        "started_at": caps.started_at,
        "devices": [
            {"backend": d.backend, "name": d.name, "type": d.type, "slug": d.slug, "vendor": d.vendor,
             "compute_units": d.compute_units, "global_mem_bytes": d.global_mem_bytes, "jobs": list(d.jobs),
             "kernel_variant": d.kernel_variant}
            for d in caps.devices
        ],  # fmt: skip
        "jobs_served": s.served,
        "failures": s.failed,
        "mean_job_ms": s.mean_job_ms,
        "in_flight": s.in_flight,
        "rejected_busy": s.rejected_busy,
        "served_by_op": dict(s.served_by_op),
        "failed_by_code": dict(s.failed_by_code),
        "schemas": dict(caps.schemas),
    }
