"""What every service process shares: SIGTERM/SIGINT -> an orderly stop, and the start-up of a
Zenoh service process (config layers, JSON logs, session, signals, the service object)."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from typing import Callable


class StopSignal:
    """Install handlers for SIGTERM and SIGINT; the main thread waits (wait()) until one came or
    another thread called set().

    The handler only sets a plain attribute. It must not call Event.set(): a handler runs in the main
    thread between bytecodes, and when the main thread is inside Event.wait() it may hold the Event's
    (non-reentrant) lock just then, so set() would wait on that lock forever. That deadlock was seen:
    `hetslam up` stayed up after SIGTERM (and after a second one) in a CI dry run."""

    POLL_S = 0.1  # how soon wait() sees a signal

    def __init__(self, signals=(signal.SIGTERM, signal.SIGINT)):
        self.event = threading.Event()  # set() by other threads
        self.received: str | None = None  # the signal's name, set by the handler
        for sig in signals:
            signal.signal(sig, self._handler)

    def _handler(self, signum, _frame) -> None:
        self.received = signal.Signals(signum).name

    def is_set(self) -> bool:
        return self.received is not None or self.event.is_set()

    def wait(self, timeout: float | None = None) -> bool:
        end = None if timeout is None else time.monotonic() + timeout
        while not self.is_set():
            step = self.POLL_S if end is None else min(self.POLL_S, end - time.monotonic())
            if step <= 0:
                return False
            self.event.wait(step)
        return True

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
