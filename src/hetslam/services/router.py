"""The Zenoh router of a local topology: a Python session in mode "router" (a full router: it routes between its clients as zenohd does).

    python -m hetslam.services.router --listen tcp/127.0.0.1:7447
"""

from __future__ import annotations

import argparse
import sys

from pydantic import BaseModel, ConfigDict, Field

from hetslam.transport.errors import ServiceConfigError
from hetslam.transport.session import DEFAULT_ROUTER, open_session

ENV_PREFIX = "HETSLAM_ROUTER_"


class RouterConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    listen: list[str] = Field(default_factory=lambda: [DEFAULT_ROUTER])
    connect: list[str] = Field(default_factory=list, description="other routers to join")
    log_level: str = "INFO"


def open_router(config: RouterConfig):
    return open_session("router", config.connect, config.listen)


def main(argv: list[str] | None = None) -> int:
    from hetslam.services.config import load_config
    from hetslam.services.logs import log_event, setup_json_logging
    from hetslam.services.process import StopSignal

    p = argparse.ArgumentParser(prog="hetslam-router", description=__doc__.splitlines()[0])
    p.add_argument("--config", help="YAML (overridden by HETSLAM_ROUTER_* env, overridden by flags)")
    p.add_argument("--listen", action="append", help="endpoint, e.g. tcp/127.0.0.1:7447 (repeatable)")
    p.add_argument("--connect", action="append")
    p.add_argument("--log-level")
    args = p.parse_args(argv)
    try:
        config = load_config(RouterConfig, args.config, ENV_PREFIX,
                             {"listen": args.listen, "connect": args.connect, "log_level": args.log_level})  # fmt: skip
        log = setup_json_logging("router", config.log_level)
        stop = StopSignal()
        session = open_router(config)
    except ServiceConfigError as exc:
        print(f"hetslam-router: error: {exc}", file=sys.stderr)
        return 2
    log_event(log, "ready", listen=config.listen, zid=str(session.zid()))
    try:
        stop.wait()
    finally:
        log_event(log, "stopping", reason=stop.received or "exit")
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
