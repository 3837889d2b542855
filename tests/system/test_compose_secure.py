"""compose.secure.yaml, laid over compose.yaml, makes the deployment secure (docs/deploy.md,
"Secure topology"): a one-shot certs service fills the secrets volume before the router starts,
the router listens on TLS only, and every service that joins the router does so over TLS with the
volume's certificates (read-only). These checks read the files; docker/system-test.sh deploys it."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
import yaml
from test_compose_files import compose_plugin

REPO = Path(__file__).resolve().parents[2]
SECRETS = "/etc/hetslam/secrets"
CONNECT = {"api": "HETSLAM_API_CONNECT", "accel-worker": "HETSLAM_WORKER_CONNECT", "accel-worker-gpu": "HETSLAM_WORKER_CONNECT",
           "accel-worker-fpga": "HETSLAM_WORKER_CONNECT", "tracker": "HETSLAM_TRACKER_CONNECT", "mapper": "HETSLAM_MAPPER_CONNECT"}  # fmt: skip


@pytest.fixture(scope="module")
def base() -> dict:
    return yaml.safe_load((REPO / "compose.yaml").read_text())


@pytest.fixture(scope="module")
def secure() -> dict:
    return yaml.safe_load((REPO / "compose.secure.yaml").read_text())


def test_every_service_of_the_base_joins_over_tls_with_the_secrets(base, secure):
    assert set(base["services"]) <= set(secure["services"]), "a service would stay on plain TCP"
    for name, var in CONNECT.items():
        env = secure["services"][name]["environment"]
        assert env[var] == "tls/router:7447", name
        assert env["HETSLAM_SECRETS"] == SECRETS, name
        assert f"secrets:{SECRETS}:ro" in secure["services"][name]["volumes"], name
    router = secure["services"]["router"]
    assert router["environment"]["HETSLAM_ROUTER_LISTEN"] == "tls/0.0.0.0:7447"  # no TCP listener left
    assert "tls/router:7447" in " ".join(secure["services"]["feed"]["command"])


def test_overridden_volumes_keep_the_base_ones(base, secure):
    """A service's volumes in the override replace none of the base's: each base mount is there too."""
    for name, svc in secure["services"].items():
        for mount in base["services"].get(name, {}).get("volumes", []):
            assert mount in svc.get("volumes", []), (name, mount)


def test_the_certs_service_fills_the_volume_before_the_router_starts(secure):
    certs = secure["services"]["certs"]
    assert certs["restart"] == "no" and certs["volumes"] == [f"secrets:{SECRETS}", "ca:/etc/hetslam/ca"]
    script = " ".join(certs["command"])
    assert f"hetslam secrets {SECRETS}" in script
    for name in ("router", "localhost", "127.0.0.1"):  # inside compose, and from the host's published port
        assert f"--router-name {name}" in script
    assert "chown -R 10001:10001" in script  # the services' user (services/*/Dockerfile) reads the keys
    assert secure["services"]["router"]["depends_on"]["certs"]["condition"] == "service_completed_successfully"
    assert "secrets" in secure["volumes"]
    assert "--ca-dir /etc/hetslam/ca" in script  # the CA's key stays out of the volume the services mount
    assert not [n for n, s in secure["services"].items() if n != "certs" and any("ca:" in v for v in s.get("volumes", []))]


def test_docker_compose_config_of_both_files_is_clean():
    docker = compose_plugin()
    if docker is None:
        pytest.skip("no `docker compose` plugin here (docker/compose-plugin.sh installs one)")
    args = [docker, "compose", "-f", "compose.yaml", "-f", "compose.secure.yaml", "--profile", "gpu", "--profile", "fpga",
            "--profile", "feed", "config", "-q"]  # fmt: skip
    r = subprocess.run(args, capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 0 and r.stderr == "", r.stderr
