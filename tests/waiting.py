"""Polling for a condition in the integration tests of processes (services, routers)."""

from __future__ import annotations

import time


def wait_until(cond, what: str, timeout_s: float = 30.0, poll_s: float = 0.1):
    """cond()'s first truthy value, polled every poll_s; AssertionError naming `what` after timeout_s."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = cond()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(poll_s)
