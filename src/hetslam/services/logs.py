"""Structured logs: one JSON object per line on stderr, so a log collector can parse every field."""

from __future__ import annotations

import json
import logging
import sys
import time


class JsonFormatter(logging.Formatter):
    def __init__(self, service: str):
        super().__init__()
        self.service = service

    def format(self, record: logging.LogRecord) -> str:
        out = {
            "ts": round(record.created, 6),
            "time": time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(record.created)) + f".{int(record.msecs):03d}Z",
            "level": record.levelname,
            "service": self.service,
            "logger": record.name,
            "event": record.getMessage(),
        }
        out.update(getattr(record, "fields", {}) or {})
        if record.exc_info:
            out["exception"] = self.formatException(record.exc_info)
        return json.dumps(out, default=str)


def setup_json_logging(service: str, level: str = "INFO", stream=None) -> logging.Logger:
    """Route the root logger to JSON lines; -> the service's logger."""
    handler = logging.StreamHandler(stream or sys.stderr)
    handler.setFormatter(JsonFormatter(service))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(level.upper())
    return logging.getLogger(f"hetslam.{service}")


def log_event(logger: logging.Logger, event: str, level: int = logging.INFO, **fields) -> None:
    """logger.info(event) with structured fields (kept as JSON keys by JsonFormatter)."""
    logger.log(level, event, extra={"fields": fields})
