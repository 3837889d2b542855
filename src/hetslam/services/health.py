"""Health of a service process over Zenoh: a queryable at hetslam/health/<service>/<id> that answers a
JSON object (state, runs, counters of rejected messages, ...), and the client side that asks for it.

JSON, not protobuf: health is read by people and scripts (like GET /health), never parsed by a
service on the data path, and its fields differ per service.
"""

from __future__ import annotations

import json
import logging
import time
from typing import Callable

from hetslam.transport import keys
from hetslam.transport.errors import ServiceUnavailableError

log = logging.getLogger("hetslam.services.health")
JSON_ENCODING = "application/json"


class HealthQueryable:
    """Serve describe() (-> JSON-ready dict) at keys.health(service, service_id)."""

    def __init__(self, session, service: str, service_id: str, describe: Callable[[], dict]):
        self.key = keys.health(service, service_id)
        self._describe = describe
        self._service, self._id = service, service_id
        self._started = time.time()
        self._q = session.declare_queryable(self.key, self._on_query)

    def _on_query(self, query) -> None:
        try:
            body = dict(self._describe(), service=self._service, id=self._id, started_at=self._started)
            query.reply(self.key, json.dumps(body, default=str).encode(), encoding=JSON_ENCODING)
        except Exception as exc:  # a failing describe must not kill the queryable
            log.exception("health query failed: %s", exc)
            query.reply_err(f"health of {self._service} {self._id} failed: {exc}".encode())

    def close(self) -> None:
        self._q.undeclare()


def query_health(session, service: str = "*", timeout_s: float = 2.0) -> list[dict]:
    """Health of every reachable process of a service ("*": all services), sorted by (service, id)."""
    import zenoh

    out = []
    for reply in session.get(keys.all_health(service), target=zenoh.QueryTarget.ALL,
                             consolidation=zenoh.ConsolidationMode.NONE, timeout=timeout_s):  # fmt: skip
        if reply.ok is None:
            continue
        try:
            out.append(json.loads(reply.ok.payload.to_bytes()))
        except ValueError as exc:
            log.warning("undecodable health reply from %s: %s", reply.ok.key_expr, exc)
    return sorted(out, key=lambda d: (d.get("service", ""), d.get("id", "")))


def wait_for_service(session, service: str, timeout_s: float = 30.0) -> dict:
    """Block until one process of `service` answers its health query; -> its health. Raises
    ServiceUnavailableError naming the service when none does in time."""
    deadline = time.monotonic() + timeout_s
    while True:
        found = query_health(session, service, timeout_s=1.0)
        if found:
            return found[0]
        if time.monotonic() > deadline:
            raise ServiceUnavailableError(f"no {service} service answered on {keys.all_health(service)} within {timeout_s:.0f} s")
        time.sleep(0.2)
