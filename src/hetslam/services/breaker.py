"""A circuit breaker per accelerator worker: a worker that answers wrong or late is quarantined.

States (docs/protocol.md, "Checked workers"):
- closed: jobs are routed to the worker;
- open: quarantined after a wrong answer (a result that fails accel/result_checks.py), a timeout,
  a lost job (zero replies) or an undecodable reply; no job is routed to it until `backoff_s` has
  passed; each failure in a row doubles the backoff (base_s, 2 base_s, ... up to max_s);
- half_open: the backoff has passed: the next job may go to it as one probe (only one at a time);
  a good answer closes the breaker (and resets the backoff), a failure opens it again, longer.
A worker whose liveliness token comes back after it had gone (a restarted process) is probed at
once: half_open, keeping its failure count.

Time is passed in (monotonic seconds), so the state machine is a plain object tested without sleeps.
"""

from __future__ import annotations

from dataclasses import dataclass

CLOSED, OPEN, HALF_OPEN = "closed", "open", "half_open"


@dataclass
class CircuitBreaker:
    base_s: float = 2.0
    max_s: float = 120.0
    state: str = CLOSED
    failures_in_row: int = 0
    quarantines: int = 0  # times it opened
    open_until: float = 0.0
    probing: bool = False  # a half-open probe is in flight
    last_reason: str = ""

    def backoff_s(self) -> float:
        return min(self.max_s, self.base_s * 2 ** max(0, self.failures_in_row - 1))

    def allows(self, now: float) -> bool:
        """May a job be routed here now? (Does not reserve: call begin() for the one chosen.)"""
        if self.state == CLOSED:
            return True
        if self.state == OPEN and now >= self.open_until:
            self.state = HALF_OPEN
        return self.state == HALF_OPEN and not self.probing

    def begin(self) -> None:
        if self.state == HALF_OPEN:
            self.probing = True

    def success(self) -> None:
        self.state, self.failures_in_row, self.probing, self.last_reason = CLOSED, 0, False, ""

    def failure(self, now: float, reason: str) -> float:
        """Open (again); -> the backoff in seconds."""
        self.failures_in_row += 1
        self.quarantines += 1
        self.state, self.probing, self.last_reason = OPEN, False, reason
        self.open_until = now + self.backoff_s()
        return self.backoff_s()

    def neutral(self) -> None:
        """An attempt that says nothing about the worker (BAD_JOB, BUSY): a probe slot is freed."""
        self.probing = False

    def came_back(self) -> None:
        """Its liveliness token appeared again (a restarted worker): probe it now."""
        if self.state == OPEN:
            self.state, self.probing = HALF_OPEN, False

    def view(self, now: float) -> dict:
        return {"state": self.state, "quarantines": self.quarantines, "failures_in_row": self.failures_in_row,
                "open_s_left": max(0.0, self.open_until - now) if self.state == OPEN else 0.0,
                "last_reason": self.last_reason}  # fmt: skip
