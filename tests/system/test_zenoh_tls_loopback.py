"""The multi-host TLS example of docs/deploy.md, tried on loopback: certificates from
docker/tls/make-certs.sh, a router session with docker/tls/router-tls.json5 and a client with
docker/tls/client-tls.json5 (their /etc/hetslam/tls paths pointed at a temporary folder). A query
crosses the mutual-TLS link; a client whose certificate comes from another CA is refused."""

from __future__ import annotations

import json
import shutil
import socket
import subprocess
from pathlib import Path

import pytest
from needs import import_or_skip

zenoh = import_or_skip("zenoh", "zenoh", "eclipse-zenoh (the 'services' extra) is not installed")
REPO = Path(__file__).resolve().parents[2]
TLS = REPO / "docker" / "tls"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def make_certs(out: Path, router_names: str, *clients: str) -> Path:
    subprocess.run([str(TLS / "make-certs.sh"), str(out), router_names, *clients], check=True, capture_output=True)
    return out


def session_config(example: str, cert_dir: Path, mode: str, listen=(), connect=(), client_name: str = "client"):
    text = (TLS / example).read_text().replace("/etc/hetslam/tls", str(cert_dir))
    text = text.replace(f"{cert_dir}/client", f"{cert_dir}/{client_name}")
    path = cert_dir / f"{mode}-{client_name}-{example}"
    path.write_text(text)
    cfg = zenoh.Config.from_file(str(path))
    cfg.insert_json5("mode", json.dumps(mode))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    if listen:
        cfg.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect:
        cfg.insert_json5("connect/endpoints", json.dumps(list(connect)))
        cfg.insert_json5("connect/timeout_ms", json.dumps({mode: 1000}))  # loopback: a refused link fails fast
    return cfg


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    if shutil.which("openssl") is None:
        pytest.skip("openssl not installed (Debian: apt-get install openssl)")
    root = tmp_path_factory.mktemp("tls")
    main = make_certs(root / "main", "localhost", "worker-host")
    other = make_certs(root / "other", "elsewhere", "worker-host")  # same client name, another CA
    # a host that trusts the right CA but shows a certificate the router's CA did not sign
    stranger = root / "stranger"
    stranger.mkdir()
    shutil.copy(main / "ca.pem", stranger / "ca.pem")
    for name in ("worker-host.pem", "worker-host-key.pem"):
        shutil.copy(other / name, stranger / name)
    return main, stranger


@pytest.fixture(scope="module")
def router(certs):
    main, _ = certs
    port = free_port()
    session = zenoh.open(session_config("router-tls.json5", main, "router", listen=[f"tls/127.0.0.1:{port}"]))
    queryable = session.declare_queryable("hetslam/tls-probe", lambda q: q.reply("hetslam/tls-probe", b"pong"))
    yield port
    queryable.undeclare()
    session.close()


def test_a_client_with_a_certificate_of_the_ca_queries_over_mutual_tls(certs, router):
    main, _ = certs
    client = zenoh.open(session_config("client-tls.json5", main, "client", connect=[f"tls/localhost:{router}"], client_name="worker-host"))
    try:
        replies = [r.ok.payload.to_bytes() for r in client.get("hetslam/tls-probe", timeout=5.0) if r.ok is not None]
    finally:
        client.close()
    assert replies == [b"pong"]


def test_a_client_whose_certificate_another_ca_signed_is_refused(certs, router):
    _, stranger = certs
    with pytest.raises(zenoh.ZError):
        zenoh.open(session_config("client-tls.json5", stranger, "client", connect=[f"tls/localhost:{router}"], client_name="worker-host"))


def test_the_router_certificate_names_what_clients_connect_to(certs, router):
    """verify_name_on_connect: the certificate names localhost only, so dialing the same socket
    as 127.0.0.1 fails."""
    main, _ = certs
    with pytest.raises(zenoh.ZError):
        zenoh.open(session_config("client-tls.json5", main, "client", connect=[f"tls/127.0.0.1:{router}"], client_name="worker-host"))


def test_hetslam_sessions_take_the_tls_settings_from_hetslam_zenoh_config(certs, router, monkeypatch):
    """What a worker, tracker, mapper or API on another host does: HETSLAM_ZENOH_CONFIG names the
    client example, the service's own connect endpoint is the router's TLS address."""
    from hetslam.transport.errors import ServiceConfigError
    from hetslam.transport.session import open_session

    main, _ = certs
    text = (TLS / "client-tls.json5").read_text().replace("/etc/hetslam/tls", str(main))
    example = main / "hetslam-client-tls.json5"
    example.write_text(text.replace(f"{main}/client", f"{main}/worker-host"))
    monkeypatch.setenv("HETSLAM_ZENOH_CONFIG", str(example))
    session = open_session("client", connect=[f"tls/localhost:{router}"], connect_timeout_s=1.0)
    try:
        replies = [r.ok.payload.to_bytes() for r in session.get("hetslam/tls-probe", timeout=5.0) if r.ok is not None]
    finally:
        session.close()
    assert replies == [b"pong"]
    monkeypatch.setenv("HETSLAM_ZENOH_CONFIG", str(main / "missing.json5"))
    with pytest.raises(ServiceConfigError, match="HETSLAM_ZENOH_CONFIG"):
        open_session("client", connect=[f"tls/localhost:{router}"], connect_timeout_s=1.0)
