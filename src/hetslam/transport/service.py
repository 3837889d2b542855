"""What every service process shares: SIGTERM/SIGINT -> an orderly stop."""

from __future__ import annotations

import signal
import threading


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
