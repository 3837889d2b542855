"""Counting what the router's access control refuses.

Zenoh (eclipse-zenoh 1.10, the PyPI wheel, built without its `stats` feature) exposes no counter
of denied messages and no callback. Its interceptors only write TRACE lines, through its Rust log,
to this process's stdout (fd 1). Seen on that version (tests/integration/test_services_secure.py):

    rx-1 ThreadId(09) ...access_control: <zid> on Interface(lo)+CertCommonName(feeder)+Transport(Tls)+<zid> is unauthorized to Put (ingress) on hetslam/run/x/keyframes
    rx-1 ThreadId(09) ...interceptor: Msg intercepted!
    rx-1 ThreadId(09) ...access_control: Using cached result: <zid> is unauthorized to Put (ingress) on hetslam/run/x/keyframes
    rx-1 ThreadId(09) ...interceptor: Msg intercepted!

A decision line alone is not a refused message: when a client declares a key expression, Zenoh
evaluates (and logs) every kind of message for it once, to cache the answers. A refused message
is a decision followed, on the same thread, by "Msg intercepted!" (the message dropped). So the
router turns that log on for the interceptor module alone, points fd 1 into a pipe and reads it
here: each drop is counted by (role, flow, message) of the decision just before it on its
thread (the role from the certificate's common name; cached lines carry only the session id,
mapped back to the role seen first), and logged as a JSON event the 1st, 2nd, 4th, 8th, ... time
per (role, flow, message, key); any other line of Zenoh's log goes on to the real stdout. Python's
own output is moved off fd 1 first (sys.stdout gets a copy of the original descriptor).

Ingress refusals are messages a client sent and may not (a forged put, a declaration); egress
refusals are messages the router did not forward to a client that may not see them (e.g. a
subscriber's declaration not passed on to a client that may not publish there), part of normal
operation.
"""

from __future__ import annotations

import logging
import os
import re
import sys
import threading
from collections import Counter

INTERCEPTOR_MODULE = "zenoh::net::routing::interceptor"
_ANSI = re.compile(r"\x1b\[[0-9;]*m")
_THREAD = re.compile(r"ThreadId\((\d+)\)")
_DECISION = re.compile(r"(?:Using cached result: )?(?P<zid>[0-9a-f]+)(?: on (?P<who>\S+))? is (?P<verdict>unauthorized|authorized) "
                       r"to (?P<message>.+?) \((?P<flow>ingress|egress)\) on (?P<key>\S+)")  # fmt: skip
_INTERCEPTED = "Msg intercepted!"
MAX_KEYS = 4096  # distinct (role, flow, message, key) whose log lines are rate-limited one by one
_CN = re.compile(r"CertCommonName\(([^)]*)\)")
_USER = re.compile(r"Username\(([^)]*)\)")


def parse_decision(line: str) -> dict | None:
    """One line of Zenoh's access-control log -> {verdict, zid, role (None in a cached line),
    message, flow, key}, or None."""
    m = _DECISION.search(_ANSI.sub("", line))
    if m is None:
        return None
    who = m["who"] or ""
    cn = _CN.search(who) or _USER.search(who)
    role = cn.group(1) if cn else ("(no certificate)" if who else None)
    return {"verdict": m["verdict"], "zid": m["zid"], "role": role, "message": m["message"], "flow": m["flow"],
            "key": m["key"]}  # fmt: skip


class DenialCounter:
    """Messages the access control dropped, fed line by line (feed) or from a pipe (capture_stdout)."""

    def __init__(self, log: logging.Logger | None = None):
        self.log = log or logging.getLogger("hetslam.router.acl")
        self.denied: Counter = Counter()  # (role, flow, message) -> messages dropped
        self.unattributed = 0  # drops with no refusal logged just before them on their thread
        self._per_key: Counter = Counter()
        self._role_of_zid: dict[str, str] = {}
        self._last: dict[str, dict] = {}  # thread -> its latest decision
        self._lock = threading.Lock()
        self._passthrough = None

    def feed(self, line: str) -> bool:
        """-> whether the line was the interceptors' (else the caller passes it on)."""
        line = _ANSI.sub("", line)
        t = _THREAD.search(line)
        thread = t.group(1) if t else ""
        if _INTERCEPTED in line:
            with self._lock:
                d = self._last.pop(thread, None)
                if d is None or d["verdict"] != "unauthorized":
                    self.unattributed += 1
                    return True
                self.denied[(d["role"], d["flow"], d["message"])] += 1
                k = (d["role"], d["flow"], d["message"], d["key"])
                if k not in self._per_key and len(self._per_key) >= MAX_KEYS:
                    k = (d["role"], d["flow"], d["message"], "(other keys)")  # bounded: keys are the sender's choice
                self._per_key[k] += 1
                n = self._per_key[k]
            if n & (n - 1) == 0:  # 1, 2, 4, 8, ...: a flood costs log2(n) lines
                from hetslam.services.logs import log_event

                log_event(self.log, "refused", logging.WARNING, role=d["role"], flow=d["flow"], message=d["message"],
                          key=d["key"], count=n)  # fmt: skip
            return True
        d = parse_decision(line)
        if d is None:
            return INTERCEPTOR_MODULE in line and "caching permissions" in line
        with self._lock:
            if d["role"] is None:
                d["role"] = self._role_of_zid.get(d["zid"], f"session {d['zid']}")
            else:
                self._role_of_zid.setdefault(d["zid"], d["role"])
            self._last[thread] = d
        return True

    def describe(self) -> dict:
        with self._lock:
            by = [{"role": r, "flow": f, "message": m, "count": c} for (r, f, m), c in sorted(self.denied.items())]
            ingress = sum(c for (_, f, _), c in self.denied.items() if f == "ingress")
            egress = sum(c for (_, f, _), c in self.denied.items() if f == "egress")
            return {"refused_ingress": ingress, "refused_egress": egress, "refused": by,
                    "dropped_unattributed": self.unattributed}  # fmt: skip

    # -- reading Zenoh's log from this process's stdout --------------------------------------
    def capture_stdout(self) -> None:
        """Move Python's stdout off fd 1, point fd 1 into a pipe read by a thread, and turn on
        Zenoh's access-control log. Call before the router's session opens (Zenoh's logger is
        installed once per process)."""
        import zenoh

        sys.stdout.flush()
        real = os.dup(1)
        read_fd, write_fd = os.pipe()
        os.dup2(write_fd, 1)
        os.close(write_fd)
        sys.stdout = os.fdopen(real, "w", buffering=1)
        self._passthrough = sys.stdout
        threading.Thread(target=self._read, args=(read_fd,), name="acl-log", daemon=True).start()
        base = os.environ.get("RUST_LOG", "warn")
        os.environ["RUST_LOG"] = f"{base},{INTERCEPTOR_MODULE}=trace"
        zenoh.try_init_log_from_env()

    def _read(self, fd: int) -> None:
        with os.fdopen(fd, "r", errors="replace") as pipe:
            for line in pipe:
                if not self.feed(line) and self._passthrough is not None:
                    self._passthrough.write(_ANSI.sub("", line))
