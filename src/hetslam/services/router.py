"""The Zenoh router of a local topology: a Python session in mode "router" (a full router: it routes between its clients as zenohd does).

    python -m hetslam.services.router --listen tcp/127.0.0.1:7447 [--max-message-bytes 33554432]
    python -m hetslam.services.router --listen tls/127.0.0.1:7447 --secrets DIR   # a secure topology

With secrets (--secrets or HETSLAM_SECRETS) it listens over mutual TLS with the router's
certificate, enforces the per-role access control (transport/roles.py) and counts what it refuses
(services/denials.py), served as JSON at hetslam/health/router/<id>.

A message larger than max_message_bytes is not reassembled: Zenoh fragments a large message on the
link and the router's receiver drops one whose fragments add up to more than its
`transport/link/rx/max_message_size` (Zenoh's default: 1 GiB), so a 64 MB garbage put costs the router
at most that much memory, briefly, and reaches no subscriber. The drop is Zenoh's own (a trace-level
line in its log, RUST_LOG=zenoh_transport=trace); this process cannot count it.
"""

from __future__ import annotations

import argparse
import os
import sys

from pydantic import BaseModel, ConfigDict, Field

from hetslam.transport.certificates import ENV_SECRETS
from hetslam.transport.errors import ServiceConfigError
from hetslam.transport.session import DEFAULT_ROUTER, zenoh_config

ENV_PREFIX = "HETSLAM_ROUTER_"
# Frames are at most the tracker's max_frame_bytes (24 MiB). The largest other messages carry whole
# keyframes (~0.17 MB each at 2000 keypoints): a tracker's whole-map resend (InitialMap) or a loop
# correction's MapUpdate of a map of ~190 keyframes reaches 32 MiB; a longer run needs a larger limit
# (docs/deploy.md "Limits"). Measured: a 64 MB put raised the router's RSS by 72 MB without a limit,
# by 32 MB with this one (the fragments held until they pass the limit).
DEFAULT_MAX_MESSAGE_BYTES = 32 * 1024 * 1024


class RouterConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    listen: list[str] = Field(default_factory=lambda: [DEFAULT_ROUTER])
    connect: list[str] = Field(default_factory=list, description="other routers to join")
    max_message_bytes: int = Field(DEFAULT_MAX_MESSAGE_BYTES, ge=65536,
                                   description="largest message the router reassembles; larger ones are dropped")
    log_level: str = "INFO"
    secrets: str | None = Field(None, description="a secure topology's certificates (default $HETSLAM_SECRETS)")
    router_id: str = "router"
    count_refusals: bool = Field(True, description="secure: count refused messages from Zenoh's interceptor log "
                                                   "(services/denials.py); false: enforce without counting")


def open_router(config: RouterConfig):
    import zenoh

    cfg = zenoh_config("router", config.connect, config.listen, role="router", secrets=config.secrets)
    cfg.insert_json5("transport/link/rx/max_message_size", str(int(config.max_message_bytes)))
    try:
        return zenoh.open(cfg)
    except zenoh.ZError as exc:
        raise ServiceConfigError(f"cannot open the zenoh router (connect {config.connect}, listen {config.listen}): {exc}") from None


def secure(config: RouterConfig) -> bool:
    return bool(config.secrets or os.environ.get(ENV_SECRETS))


def main(argv: list[str] | None = None) -> int:
    from hetslam.services.config import load_config
    from hetslam.services.logs import log_event, setup_json_logging
    from hetslam.services.process import StopSignal

    p = argparse.ArgumentParser(prog="hetslam-router", description=__doc__.splitlines()[0])
    p.add_argument("--config", help="YAML (overridden by HETSLAM_ROUTER_* env, overridden by flags)")
    p.add_argument("--listen", action="append", help="endpoint, e.g. tcp/127.0.0.1:7447 (repeatable)")
    p.add_argument("--connect", action="append")
    p.add_argument("--max-message-bytes", type=int,
                   help=f"largest message reassembled and routed (default {DEFAULT_MAX_MESSAGE_BYTES})")
    p.add_argument("--log-level")
    p.add_argument("--secrets", help=f"a secure topology's certificates (default ${ENV_SECRETS}): TLS only, access control per role")
    args = p.parse_args(argv)
    try:
        config = load_config(RouterConfig, args.config, ENV_PREFIX,
                             {"listen": args.listen, "connect": args.connect, "log_level": args.log_level,
                              "max_message_bytes": args.max_message_bytes, "secrets": args.secrets})  # fmt: skip
        log = setup_json_logging("router", config.log_level)
        stop = StopSignal()
        denials = None
        if secure(config) and config.count_refusals:
            from hetslam.services.denials import DenialCounter

            denials = DenialCounter(log)
            denials.capture_stdout()  # before the session: Zenoh installs its logger once
        session = open_router(config)
        health = None
        if denials is not None:
            from hetslam.services.health import HealthQueryable

            health = HealthQueryable(session, "router", config.router_id, lambda: dict(denials.describe(), state="ok"))
    except ServiceConfigError as exc:
        print(f"hetslam-router: error: {exc}", file=sys.stderr)
        return 2
    log_event(log, "ready", listen=config.listen, zid=str(session.zid()), max_message_bytes=config.max_message_bytes,
              access_control=denials is not None)
    try:
        stop.wait()
    finally:
        log_event(log, "stopping", reason=stop.received or "exit", **(denials.describe() if denials else {}))
        if health is not None:
            health.close()
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
