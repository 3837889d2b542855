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
import os
from pathlib import Path

from hetslam.transport.errors import ServiceConfigError
from hetslam.transport.shm_allowance import this_process_shm_blocked

log = logging.getLogger("hetslam.transport.session")
_said_shm_off = False

MODES = ("client", "peer", "router")
DEFAULT_ROUTER = "tcp/127.0.0.1:7447"


def secure_settings(mode: str, role: str | None, secrets: str | None, endpoints) -> dict[str, str]:
    """The Zenoh settings (path -> JSON) of a process of a secure topology: mutual TLS with its
    role's certificate from the secrets folder (transport/certificates.py), and for the router its
    TLS listener and the per-role access control (transport/roles.py). Only TLS endpoints and only
    clients of the router: a TCP link or a peer would bypass both."""
    from hetslam.transport.certificates import ENV_SECRETS, role_paths
    from hetslam.transport.roles import access_control

    role = role or os.environ.get("HETSLAM_ROLE") or None
    if not role:
        raise ServiceConfigError(f"secrets {secrets} given ({ENV_SECRETS} or --secrets) but this process has no role "
                                 "to join as (set HETSLAM_ROLE to one of the certificates' roles)")  # fmt: skip
    if mode == "peer":
        raise ServiceConfigError("a process of a secure topology is a client of the router, not a peer (peers link "
                                 "directly and bypass the router's access control)")  # fmt: skip
    plain = [e for e in endpoints if not str(e).startswith("tls/")]
    if plain:
        raise ServiceConfigError(f"with secrets every endpoint must be TLS (tls/HOST:PORT), not {plain}")
    cert, key = role_paths(secrets, role)
    tls = {"root_ca_certificate": str(Path(secrets) / "ca.pem"), "enable_mtls": True,
           "connect_certificate": str(cert), "connect_private_key": str(key), "verify_name_on_connect": True}  # fmt: skip
    out = {}
    if mode == "router":
        tls.update(listen_certificate=str(cert), listen_private_key=str(key))
        out["access_control"] = json.dumps(access_control())
    out["transport/link/tls"] = json.dumps(tls)
    return out


def zenoh_config(mode: str = "client", connect: list[str] | tuple = (), listen: list[str] | tuple = (), connect_timeout_s: float = 10.0,
                 role: str | None = None, secrets: str | os.PathLike | None = None):  # fmt: skip
    """A zenoh.Config for `mode` with explicit endpoints. A client keeps trying to reach its router
    for connect_timeout_s, so start-up order between router and services does not matter.

    HETSLAM_ZENOH_CONFIG names a Zenoh JSON5 file to start from (TLS certificates, access control:
    docs/deploy.md); mode and endpoints given here are set on top of it, and shared memory is
    turned off where it cannot work for this process (this_process_shm_blocked).

    secrets (default: $HETSLAM_SECRETS) names the folder of a secure topology's certificates: the
    process then joins as `role` over mutual TLS (secure_settings)."""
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
    secrets = secrets or os.environ.get("HETSLAM_SECRETS") or None
    if secrets:
        for path, value in secure_settings(mode, role, str(secrets), [*connect, *listen]).items():
            cfg.insert_json5(path, value)
    if connect:
        cfg.insert_json5("connect/endpoints", json.dumps(list(connect)))
        cfg.insert_json5("connect/timeout_ms", json.dumps({mode: int(connect_timeout_s * 1000)}))
    if listen:
        cfg.insert_json5("listen/endpoints", json.dumps(list(listen)))
    return cfg


def open_session(mode: str = "client", connect: list[str] | tuple = (DEFAULT_ROUTER,), listen: list[str] | tuple = (),
                 connect_timeout_s: float = 10.0, role: str | None = None, secrets: str | os.PathLike | None = None):  # fmt: skip
    import zenoh

    cfg = zenoh_config(mode, connect, listen, connect_timeout_s, role, secrets)
    try:
        return zenoh.open(cfg)
    except zenoh.ZError as exc:
        raise ServiceConfigError(f"cannot open a zenoh {mode} session (connect {list(connect)}, listen {list(listen)}): {exc}") from None
