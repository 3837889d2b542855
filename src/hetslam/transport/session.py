"""Opening Zenoh sessions the way every hetslam process does.

Multicast scouting is off: processes find each other through the endpoints they are given (the
router's), so two topologies on one host (or two test runs) never join each other by accident.
Zenoh's shared memory is turned off in a process whose locked memory is bounded (no CAP_IPC_LOCK:
any non-root user, root in a container), where Zenoh could not use it and would drop the
shared-memory messages peers send it, and where /dev/shm is too small for the pools (Docker's
64 MiB), where Zenoh panics once it fills (transport/shm_allowance.py).
"""

from __future__ import annotations

import json
import logging

from hetslam.transport.errors import ServiceConfigError
from hetslam.transport.shm_allowance import this_process_shm_blocked

log = logging.getLogger("hetslam.transport.session")
_said_shm_off = False

MODES = ("client", "peer", "router")
DEFAULT_ROUTER = "tcp/127.0.0.1:7447"


def zenoh_config(mode: str = "client", connect: list[str] | tuple = (), listen: list[str] | tuple = (), connect_timeout_s: float = 10.0):
    """A zenoh.Config for `mode` with explicit endpoints. A client keeps trying to reach its router
    for connect_timeout_s, so start-up order between router and services does not matter.

    HETSLAM_ZENOH_CONFIG names a Zenoh JSON5 file to start from (TLS certificates, access control:
    docs/deploy.md); mode and endpoints given here are set on top of it, and shared memory is
    turned off where it cannot work for this process (this_process_shm_blocked)."""
    import os

    import zenoh

    if mode not in MODES:
        raise ServiceConfigError(f"zenoh mode {mode!r} is not one of {', '.join(MODES)}")
    if mode == "client" and not connect:
        raise ServiceConfigError("a zenoh client needs at least one connect endpoint (the router's)")
    base = os.environ.get("HETSLAM_ZENOH_CONFIG", "")
    if base:
        try:
            cfg = zenoh.Config.from_file(base)
        except Exception as exc:  # zenoh reports a bad file as a generic error
            raise ServiceConfigError(f"HETSLAM_ZENOH_CONFIG={base}: cannot load the Zenoh config: {exc}") from None
    else:
        cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(mode))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    blocked = this_process_shm_blocked()
    if blocked:
        # off, not left to fail: the links then say so at their opening and peers send every payload
        # over them, instead of shared-memory buffers this process could not map (dropped)
        cfg.insert_json5("transport/shared_memory/enabled", "false")
        global _said_shm_off
        if not _said_shm_off:
            _said_shm_off = True
            log.info("zenoh shared memory off in this process: %s (docs/deploy.md, 'Shared memory')", blocked)
    if connect:
        cfg.insert_json5("connect/endpoints", json.dumps(list(connect)))
        cfg.insert_json5("connect/timeout_ms", json.dumps({mode: int(connect_timeout_s * 1000)}))
    if listen:
        cfg.insert_json5("listen/endpoints", json.dumps(list(listen)))
    return cfg


def open_session(mode: str = "client", connect: list[str] | tuple = (DEFAULT_ROUTER,), listen: list[str] | tuple = (),
                 connect_timeout_s: float = 10.0):  # fmt: skip
    import zenoh

    cfg = zenoh_config(mode, connect, listen, connect_timeout_s)
    try:
        return zenoh.open(cfg)
    except zenoh.ZError as exc:
        raise ServiceConfigError(f"cannot open a zenoh {mode} session (connect {list(connect)}, listen {list(listen)}): {exc}") from None
