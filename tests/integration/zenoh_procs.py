"""Start and stop real hetslam service processes on loopback for integration tests (by PID)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

PYTHON = sys.executable


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_port(port: int, timeout_s: float = 15.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)
    raise TimeoutError(f"nothing listens on 127.0.0.1:{port} after {timeout_s} s")


class Proc:
    def __init__(self, args: list[str], log_path: Path, env: dict | None = None):
        self.log_path = log_path
        self._log = open(log_path, "wb")
        full_env = dict(os.environ, **(env or {}))
        self.popen = subprocess.Popen([PYTHON, *args], stdout=self._log, stderr=subprocess.STDOUT, env=full_env)
        self.pid = self.popen.pid

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def signal(self, sig: int) -> None:
        if self.popen.poll() is None:
            os.kill(self.pid, sig)

    def stop(self, timeout_s: float = 10.0) -> int:
        """SIGTERM, then SIGKILL if it does not exit in time; -> exit code."""
        if self.popen.poll() is None:
            os.kill(self.pid, signal.SIGTERM)
            try:
                self.popen.wait(timeout_s)
            except subprocess.TimeoutExpired:
                os.kill(self.pid, signal.SIGKILL)
                self.popen.wait(5)
        self._log.close()
        return self.popen.returncode


def start_router(tmp: Path, port: int | None = None) -> tuple[Proc, str]:
    port = port or free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    proc = Proc(["-m", "hetslam.services.router", "--listen", endpoint], tmp / f"router-{port}.log")
    wait_port(port)
    return proc, endpoint


def start_worker(tmp: Path, endpoint: str, worker_id: str, *extra: str, env: dict | None = None) -> Proc:
    args = ["-m", "hetslam.services.accel_worker", "--connect", endpoint, "--worker-id", worker_id, "--backends", "numpy", *extra]
    return Proc(args, tmp / f"worker-{worker_id}.log", env=env)


def client_session(endpoint: str):
    from hetslam.transport.session import open_session

    return open_session("client", [endpoint])
