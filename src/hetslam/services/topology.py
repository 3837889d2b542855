"""A whole hetslam topology as local processes on loopback: a Zenoh router (Zenoh's router mode),
N accelerator workers, the mapper (with the store), the tracker and the REST API.

Each is a child process of its own (`python -m <module>`), with OPENBLAS_NUM_THREADS=1 (the services
share few cores; BLAS threads would fight them), JSON logs to <workdir>/logs/<name>.log, stopped by
its PID: SIGTERM in reverse start order, SIGKILL for one that has not exited after a grace time.

Supervision (`hetslam up`, start_supervisor()): a child that dies is started again with the same
arguments after a backoff (1, 2, 4, ... up to 30 s; back to 1 s once it had run for a minute),
instead of stopping everything; each restart is a status line and counted, per service, in the
supervisor's health (hetslam/health/supervisor/up, and so the REST API's /health). What a
restarted service does to catch up is its own (docs/deploy.md, "Supervision").

secure=True (`hetslam up --secure`): <workdir>/secrets holds a CA, one certificate per role and the
API's token (made on first start, reused afterwards: transport/certificates.py); the router listens
on TLS only and enforces the per-role access control (transport/roles.py), every process joins with
its role's certificate (--secrets).

Direct links (a plain topology only): the workers join as Zenoh peers listening on a loopback port
of their own, the tracker as a peer, so that Zenoh's gossip through the router links the tracker's
worker pool straight to each worker and a job crosses one link, not two through the router (the
bare round trip of a 64 kB job and reply: ~0.3 ms instead of ~0.7 ms on this box, docs/protocol.md).
Everything else goes through the router as before. A secure topology keeps every process a client
of the router: peers that link directly would bypass its access control.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from hetslam.transport.errors import ServiceUnavailableError

SERVICE_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_port(port: int, timeout_s: float = 20.0, proc: "Service | None" = None) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc is not None and proc.popen.poll() is not None:
            raise ServiceUnavailableError(f"{proc.name} exited with {proc.popen.returncode} before listening on "
                                          f"127.0.0.1:{port}; see {proc.log_path}")  # fmt: skip
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)
    raise ServiceUnavailableError(f"nothing listens on 127.0.0.1:{port} after {timeout_s:.0f} s")


@dataclass
class Service:
    name: str
    args: list[str]
    log_path: Path
    popen: subprocess.Popen = field(repr=False)
    started: float = field(default_factory=time.monotonic)

    @property
    def pid(self) -> int:
        return self.popen.pid

    def alive(self) -> bool:
        return self.popen.poll() is None

    def stop(self, grace_s: float = 20.0) -> int:
        """SIGTERM, then SIGKILL after grace_s; -> exit code."""
        if self.alive():
            os.kill(self.pid, signal.SIGTERM)
            try:
                self.popen.wait(grace_s)
            except subprocess.TimeoutExpired:
                os.kill(self.pid, signal.SIGKILL)
                self.popen.wait(5)
        return self.popen.returncode

    def kill(self) -> int:
        if self.alive():
            os.kill(self.pid, signal.SIGKILL)
        return self.popen.wait(5)


def spawn(name: str, args: list[str], logs: Path, env: dict | None = None) -> Service:
    logs.mkdir(parents=True, exist_ok=True)
    log_path = logs / f"{name}.log"
    with open(log_path, "ab") as log:
        popen = subprocess.Popen([sys.executable, *args], stdout=log, stderr=subprocess.STDOUT,
                                 env=dict(os.environ, **SERVICE_ENV, **(env or {})), start_new_session=True)  # fmt: skip
    return Service(name, args, log_path, popen)


class Topology:
    """Start with start(), stop with stop() (or as a context manager).

    workdir holds logs/ and the store (runs.db unless db is given). Ports 0 pick free ones."""

    def __init__(self, workdir: str | os.PathLike, workers: int = 2, router_port: int = 7447, api_port: int = 8000,
                 settings: str = "KITTI04-12", db: str | os.PathLike | None = None, worker_backends: str = "numpy",
                 tracker_args: tuple[str, ...] = (), mapper_args: tuple[str, ...] = (), env: dict | None = None,
                 secure: bool = False, secrets: str | os.PathLike | None = None):  # fmt: skip
        self.workdir = Path(workdir)
        self.logs = self.workdir / "logs"
        self.n_workers = workers
        self.router_port = router_port or free_port()
        self.api_port = api_port or free_port()
        secrets = secrets or os.environ.get("HETSLAM_SECRETS") or None  # children would join with them anyway
        self.secrets = Path(secrets) if secrets else (self.workdir / "secrets" if secure else None)
        self.endpoint = f"{'tls' if self.secrets else 'tcp'}/127.0.0.1:{self.router_port}"
        self.api_url = f"http://127.0.0.1:{self.api_port}"
        self.settings = settings
        self.db = Path(db) if db else self.workdir / "runs.db"
        self.worker_backends = worker_backends
        self.tracker_args = tuple(tracker_args)
        self.mapper_args = tuple(mapper_args)
        self.env = env or {}
        self.services: dict[str, Service] = {}
        # supervision: restarts per service name, the time a dead one is due to start again
        self.restarts: dict[str, int] = {}
        self.last_exit: dict[str, int] = {}
        self._backoff_n: dict[str, int] = {}
        self._due: dict[str, float] = {}
        self._stopping = threading.Event()
        self._supervisor: threading.Thread | None = None
        self._supervisor_session = None
        self._supervisor_health = None

    # -- the processes -------------------------------------------------------------------------
    def _spawn(self, name: str, args: list[str], env: dict | None = None) -> Service:
        if self.secrets is not None and "--secrets" not in args:
            args = [*args, "--secrets", str(self.secrets)]
        svc = spawn(name, args, self.logs, dict(self.env, **(env or {})))
        self.services[name] = svc
        return svc

    def start_router(self) -> Service:
        if self.secrets is not None:  # made on the first start, reused afterwards
            from hetslam.transport.certificates import ensure_secrets

            ensure_secrets(self.secrets)
        svc = self._spawn("router", ["-m", "hetslam.services.router", "--listen", self.endpoint])
        wait_port(self.router_port, proc=svc)
        return svc

    # A plain topology's workers and tracker listen here for their direct links (module doc, "Direct links").
    DIRECT_LISTEN = "tcp/127.0.0.1:0"

    def direct_links(self) -> bool:
        return self.secrets is None

    def start_worker(self, i: int) -> Service:
        direct = ["--mode", "peer", "--listen", self.DIRECT_LISTEN] if self.direct_links() else []
        return self._spawn(f"worker-w{i}", ["-m", "hetslam.services.accel_worker", "--connect", self.endpoint,
                                           "--worker-id", f"w{i}", "--backends", self.worker_backends, *direct])  # fmt: skip

    def start_mapper(self) -> Service:
        return self._spawn("mapper", ["-m", "hetslam.services.mapper", "--connect", self.endpoint,
                                      "--service-id", "mapper", "--db", str(self.db), "--settings", self.settings,
                                      *self.mapper_args])  # fmt: skip

    def start_tracker(self) -> Service:
        # its pool links to the workers' listeners; a peer listens (Zenoh's default: every interface),
        # so it is given a loopback port as the workers are
        direct = ["--mode", "peer", "--listen", self.DIRECT_LISTEN] if self.direct_links() else []
        return self._spawn("tracker", ["-m", "hetslam.services.tracker", "--connect", self.endpoint,
                                       "--service-id", "tracker", "--settings", self.settings, *direct, *self.tracker_args])  # fmt: skip

    def start_api(self) -> Service:
        svc = self._spawn("api", ["-m", "hetslam.api", "--db", str(self.db), "--connect", self.endpoint,
                                  "--port", str(self.api_port)], self.api_env())  # fmt: skip
        wait_port(self.api_port, proc=svc)
        return svc

    def start(self, timeout_s: float = 60.0) -> "Topology":
        self.workdir.mkdir(parents=True, exist_ok=True)
        try:
            self.start_router()
            for i in range(self.n_workers):
                self.start_worker(i)
            self.start_mapper()  # creates the store before the API opens it read-only
            self.start_tracker()
            self.wait_ready(timeout_s)
            self.start_api()
        except BaseException:
            self.stop()
            raise
        return self

    def wait_ready(self, timeout_s: float = 60.0, session=None) -> None:
        """Until tracker and mapper answer their health queries and every worker has its token."""
        from hetslam.services.health import query_health
        from hetslam.services.pool import WorkerPool

        own = session is None
        session = session or self.session()
        try:
            deadline = time.monotonic() + timeout_s
            with WorkerPool(session) as pool:
                while True:
                    dead = [s for s in self.services.values() if not s.alive()]
                    if dead:
                        raise ServiceUnavailableError(f"{dead[0].name} exited with {dead[0].popen.returncode}; see {dead[0].log_path}")
                    up = {h.get("service") for h in query_health(session, timeout_s=1.0)}
                    n = len(pool.workers())
                    if {"tracker", "mapper"} <= up and n >= self.n_workers:
                        return
                    if time.monotonic() > deadline:
                        raise ServiceUnavailableError(f"topology not ready after {timeout_s:.0f} s: services up {sorted(up)}, "
                                                      f"{n}/{self.n_workers} workers; logs in {self.logs}")  # fmt: skip
                    time.sleep(0.2)
        finally:
            if own:
                session.close()

    def session(self, role: str = "api"):
        from hetslam.transport.session import open_session

        return open_session("client", [self.endpoint], role=role, secrets=self.secrets)

    def api_env(self) -> dict:
        """A secure topology's API requires the bearer token of <secrets>/api-token."""
        if self.secrets is None:
            return {}
        from hetslam.transport.certificates import TOKEN_FILE

        return {"HETSLAM_API_TOKEN_FILE": str(Path(self.secrets) / TOKEN_FILE)}

    def restart(self, name: str, hard: bool = False) -> Service:
        """Stop one service (SIGKILL if hard) and start it again with the same arguments."""
        old = self.services[name]
        old.kill() if hard else old.stop()
        starters = {"mapper": self.start_mapper, "tracker": self.start_tracker, "api": self.start_api}
        if name in starters:
            return starters[name]()
        return self._spawn(name, old.args)

    # -- supervision ---------------------------------------------------------------------------
    BACKOFF_BASE_S = 1.0
    BACKOFF_MAX_S = 30.0
    STABLE_S = 60.0  # a child that ran this long before it died starts again after the base backoff

    def supervise(self, now: float | None = None) -> list[str]:
        """One pass: schedule a restart for each child that died, start those that are due;
        -> status lines (one per death, one per restart)."""
        now = time.monotonic() if now is None else now
        lines = []
        for name, svc in list(self.services.items()):
            if self._stopping.is_set() or svc.alive():
                continue
            if name not in self._due:
                code = svc.popen.returncode
                self.last_exit[name] = code
                if now - svc.started >= self.STABLE_S:
                    self._backoff_n[name] = 0
                n = self._backoff_n.get(name, 0)
                delay = min(self.BACKOFF_MAX_S, self.BACKOFF_BASE_S * 2**n)
                self._backoff_n[name] = n + 1
                self._due[name] = now + delay
                lines.append(f"{name} exited with {code} (pid {svc.pid}); restart {self.restarts.get(name, 0) + 1} "
                             f"in {delay:.0f} s; log {svc.log_path}")  # fmt: skip
            elif now >= self._due[name]:
                del self._due[name]
                try:
                    new = self._respawn(name)
                except ServiceUnavailableError as exc:  # it died again while starting: the next pass reschedules
                    lines.append(f"{name} did not start again: {exc}")
                    continue
                self.restarts[name] = self.restarts.get(name, 0) + 1
                lines.append(f"{name} restarted (restart {self.restarts[name]}, pid {new.pid})")
        return lines

    def _respawn(self, name: str) -> Service:
        starters = {"router": self.start_router, "mapper": self.start_mapper, "tracker": self.start_tracker,
                    "api": self.start_api}  # fmt: skip
        return starters[name]() if name in starters else self._spawn(name, self.services[name].args)

    def supervision(self) -> dict:
        """The supervisor's health: per service its pid, whether it runs, restarts and last exit code."""
        return {"state": "stopping" if self._stopping.is_set() else "supervising",
                "services": {n: {"pid": s.pid, "alive": s.alive(), "restarts": self.restarts.get(n, 0),
                                 "last_exit": self.last_exit.get(n), "restart_due": n in self._due}
                             for n, s in list(self.services.items())}}  # fmt: skip

    def start_supervisor(self, interval_s: float = 0.5, on_line=None) -> None:
        """Supervise in a thread of this process, every interval_s; on_line(str) gets each status
        line (default: stderr). Its health answers at hetslam/health/supervisor/up."""
        from hetslam.services.health import HealthQueryable

        say = on_line or (lambda line: print(f"hetslam up: {line}", file=sys.stderr, flush=True))
        self._supervisor_session = self.session(role="supervisor")
        self._supervisor_health = HealthQueryable(self._supervisor_session, "supervisor", "up", self.supervision)

        def loop():
            while not self._stopping.wait(interval_s):
                for line in self.supervise():
                    say(line)

        self._supervisor = threading.Thread(target=loop, name="supervisor", daemon=True)
        self._supervisor.start()

    def _stop_supervisor(self) -> None:
        self._stopping.set()
        if self._supervisor is not None:
            self._supervisor.join(60)
            self._supervisor = None
        if self._supervisor_health is not None:
            self._supervisor_health.close()
            self._supervisor_health = None
        if self._supervisor_session is not None:
            self._supervisor_session.close()
            self._supervisor_session = None

    def stop(self, grace_s: float = 20.0) -> dict[str, int]:
        """Every process, in reverse start order; -> exit codes."""
        self._stop_supervisor()
        codes = {}
        for name in reversed(list(self.services)):
            codes[name] = self.services[name].stop(grace_s)
        return codes

    def describe(self) -> list[str]:
        return [f"  {n:10s} pid {s.pid:7d}  restarts {self.restarts.get(n, 0)}  log {s.log_path}"
                for n, s in self.services.items()]  # fmt: skip

    def __enter__(self) -> "Topology":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
