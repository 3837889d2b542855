"""Serve the REST API with uvicorn: YAML config < HETSLAM_API_* environment < CLI flags.

    python -m hetslam.api --db runs.db [--connect tcp/127.0.0.1:7447] [--host 127.0.0.1 --port 8000]
    HETSLAM_API_TOKEN=secret python -m hetslam.api ...        # every route but /health needs the token
    HETSLAM_API_TOKEN_FILE=secrets/api-token python -m hetslam.api ...   # the token read from a file
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from hetslam.errors import HetslamError

ENV_PREFIX = "HETSLAM_API_"


class ApiConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    db: str = Field("hetslam-runs.db", description="SQLite store written by the mapper (opened read-only)")
    host: str = "127.0.0.1"
    port: int = Field(8000, ge=0, le=65535)
    connect: list[str] = Field(default_factory=list, description="Zenoh router endpoints; empty: /workers answers 503")
    mode: Literal["client", "peer"] = "client"
    workers_timeout_s: float = Field(1.0, gt=0)
    token: str = Field("", description="bearer token every route but /health needs (HETSLAM_API_TOKEN); empty: open")
    token_file: str = Field("", description="a file holding the token (HETSLAM_API_TOKEN_FILE), read at start")
    log_level: str = "INFO"
    secrets: str | None = Field(None, description="a secure topology's certificates folder (default $HETSLAM_SECRETS): join as this role over mutual TLS")

    def bearer_token(self) -> str | None:
        """The token to require, or None (open API). ServiceConfigError for an unreadable or empty file,
        or both token and token_file given."""
        from hetslam.transport.errors import ServiceConfigError

        if self.token and self.token_file:
            raise ServiceConfigError("ApiConfig: give token or token_file, not both")
        if self.token_file:
            try:
                text = Path(self.token_file).read_text().strip()
            except OSError as exc:
                raise ServiceConfigError(f"ApiConfig: token_file {self.token_file}: cannot read ({exc})") from None
            if not text:
                raise ServiceConfigError(f"ApiConfig: token_file {self.token_file} is empty")
            return text
        return self.token.strip() or None


def _server_class():
    import contextlib
    import signal

    import uvicorn

    class Server(uvicorn.Server):
        """uvicorn stops on SIGTERM (stop accepting, finish requests, shut the app down), then
        re-raises the signal, so the process would die by it; a clean stop should exit 0."""

        @contextlib.contextmanager
        def capture_signals(self):
            def handler(signum, _frame):
                if self.should_exit and signum == signal.SIGINT:
                    self.force_exit = True  # a second Ctrl-C: do not wait for open connections
                self.should_exit = True

            old = {sig: signal.signal(sig, handler) for sig in (signal.SIGTERM, signal.SIGINT)}
            try:
                yield
            finally:
                for sig, h in old.items():
                    signal.signal(sig, h)

    return Server


def main(argv: list[str] | None = None) -> int:
    import uvicorn

    from hetslam.api.app import create_app
    from hetslam.api.workers import ZenohWorkers
    from hetslam.store import SqliteStore
    from hetslam.services.config import load_config
    from hetslam.services.logs import log_event, setup_json_logging
    from hetslam.transport.session import open_session

    _Server = _server_class()

    p = argparse.ArgumentParser(prog="hetslam-api", description="hetslam REST API")
    p.add_argument("--config")
    p.add_argument("--db")
    p.add_argument("--host")
    p.add_argument("--port", type=int)
    p.add_argument("--connect", action="append")
    p.add_argument("--mode", choices=["client", "peer"])
    p.add_argument("--workers-timeout-s", type=float)
    p.add_argument("--token-file", help="file holding the bearer token (the token itself: HETSLAM_API_TOKEN only, "
                                        "so it stays out of the process list)")
    p.add_argument("--log-level")
    p.add_argument("--secrets", help="a secure topology's certificates (default $HETSLAM_SECRETS): join as the api role")
    args = p.parse_args(argv)
    session = None
    try:
        cfg = load_config(ApiConfig, args.config, ENV_PREFIX, {k: v for k, v in vars(args).items() if k != "config"})
        log = setup_json_logging("api", cfg.log_level)
        if not Path(cfg.db).exists():
            SqliteStore(cfg.db).close()  # an empty store: the API may start before the mapper
        store = SqliteStore(cfg.db, readonly=True)
        token = cfg.bearer_token()
        workers = None
        if cfg.connect:
            session = open_session(cfg.mode, cfg.connect, role="api", secrets=cfg.secrets)
            workers = ZenohWorkers(session, cfg.workers_timeout_s)
    except HetslamError as exc:
        print(f"hetslam-api: error: {exc}", file=sys.stderr)
        return 2
    log_event(log, "ready", host=cfg.host, port=cfg.port, db=cfg.db, connect=cfg.connect, token=token is not None)
    try:
        server = _Server(uvicorn.Config(create_app(store, workers, token), host=cfg.host, port=cfg.port, log_config=None,
                                        log_level=cfg.log_level.lower()))  # fmt: skip
        server.run()
    finally:
        store.close()
        if session is not None:
            session.close()
        log_event(log, "stopped")
    return 0


if __name__ == "__main__":
    sys.exit(main())
