"""The services' one way to publish a result message (tracker and mapper): encoded, checked against
the router's message limit, put with congestion control BLOCK."""

from __future__ import annotations

import logging
import os

from hetslam.services.logs import log_event
from hetslam.transport import codec

# services/router.py's default; a router started with another limit is told to its clients through
# the same variable (HETSLAM_ROUTER_MAX_MESSAGE_BYTES) where they share an environment, as under `hetslam up`
ROUTER_LIMIT_ENV = "HETSLAM_ROUTER_MAX_MESSAGE_BYTES"


def router_message_limit() -> int:
    from hetslam.services.router import DEFAULT_MAX_MESSAGE_BYTES

    try:
        return int(os.environ.get(ROUTER_LIMIT_ENV, DEFAULT_MAX_MESSAGE_BYTES))
    except ValueError:
        return DEFAULT_MAX_MESSAGE_BYTES


def put_result(session, lock, key: str, msg, log: logging.Logger) -> int:
    """Publish msg on key; -> its size in bytes. BLOCK: Zenoh's default (DROP) loses messages when a
    queue is full, and a lost pose or keyframe is a lost result, not a stale one. A message over the
    router's limit is put all the same (the router may have a larger one) but logged as an error
    naming the setting: a router with the default drops it and no subscriber would know
    (a whole-map resend or snapshot of more than ~190 keyframes, docs/deploy.md "Limits")."""
    import zenoh

    payload, encoding = codec.encode(msg)
    size = len(payload)
    limit = router_message_limit()
    if size > limit:
        log_event(log, "message larger than the router's max_message_bytes: a router with that limit drops it",
                  logging.ERROR, key=key, bytes=size, limit=limit, message=type(msg).__name__,
                  fix=f"start the router with a larger max_message_bytes ({ROUTER_LIMIT_ENV})")  # fmt: skip
    with lock:
        session.put(key, payload, encoding=encoding, congestion_control=zenoh.CongestionControl.BLOCK)
    return size
