"""What every service process shares: SIGTERM/SIGINT -> an orderly stop, and the start-up of a
Zenoh service process (config layers, JSON logs, session, signals, the service object)."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from typing import Callable


class StopSignal:
    """Install handlers for SIGTERM and SIGINT that set an event; the main thread waits on it."""

    def __init__(self, signals=(signal.SIGTERM, signal.SIGINT)):
        self.event = threading.Event()
        self.received: str | None = None
        for sig in signals:
            signal.signal(sig, self._handler)

    def _handler(self, signum, _frame) -> None:
        self.received = signal.Signals(signum).name
        self.event.set()

    def wait(self, timeout: float | None = None) -> bool:
        return self.event.wait(timeout)

    def set(self) -> None:
        self.event.set()


def run_service_process(name: str, parser: argparse.ArgumentParser, config_model, env_prefix: str,
                        make_service: Callable, argv: list[str] | None = None) -> int:
    """main() of a Zenoh service (tracker, mapper): config YAML < `env_prefix`* environment < flags,
    JSON logs, signal handlers, a client/peer session, make_service(config, session, log).start();
    then wait for SIGTERM/SIGINT, stop the service and close the session. -> exit code: 0 after an
    orderly stop, 2 for bad config (printed as `hetslam-<name>: error: ...`).

    The config model needs the fields log_level, mode, connect, listen and secrets (the process joins
    as the role `name`); the parser a --config
    flag, and every other flag named as a config field (None: not given)."""
    from hetslam.errors import HetslamError
    from hetslam.services.config import load_config
    from hetslam.services.logs import setup_json_logging
    from hetslam.transport.session import open_session

    if "--secrets" not in parser._option_string_actions:
        parser.add_argument("--secrets", help="a secure topology's certificates (default $HETSLAM_SECRETS): join as "
                            f"the {name} role over mutual TLS")  # fmt: skip
    args = parser.parse_args(argv)
    session = None
    try:
        cli = {k: v for k, v in vars(args).items() if k != "config"}
        config = load_config(config_model, args.config, env_prefix, cli)
        log = setup_json_logging(name, config.log_level)
        stop = StopSignal()
        session = open_session(config.mode, config.connect, config.listen, role=name, secrets=getattr(config, "secrets", None))
        service = make_service(config, session, log)
        service.start()
    except HetslamError as exc:
        if session is not None:
            session.close()
        print(f"hetslam-{name}: error: {exc}", file=sys.stderr)
        return 2
    try:
        stop.wait()
    finally:
        service.stop(stop.received or "exit")
        session.close()
    return 0
