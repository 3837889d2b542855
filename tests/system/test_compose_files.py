"""compose.yaml and the service Dockerfiles keep the promises docs/deploy.md makes: every service
builds FROM the BASE_IMAGE argument, shares the dependency layers, runs as a non-root user under an
init, workers scale, GPU/FPGA workers sit in their profiles with their devices. These checks read
the files (no Docker needed); `docker compose config` itself runs where the plugin is installed.
The deployment running for real is docker/system-test.sh (`make system-test`)."""

from __future__ import annotations

import importlib.util
import re
import shutil
import subprocess
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[2]
COMPOSE = REPO / "compose.yaml"
SERVICE_IMAGES = {"router": "zenoh-router", "api": "api", "accel-worker": "accel-worker", "tracker": "tracker", "mapper": "mapper"}


@pytest.fixture(scope="module")
def compose() -> dict:
    return yaml.safe_load(COMPOSE.read_text())


def dockerfile(folder: str) -> str:
    return (REPO / "services" / folder / "Dockerfile").read_text()


def shared_prefix(text: str) -> list[str]:
    """The instructions down to the package install, without comments (the cached layers)."""
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    end = next(i for i, ln in enumerate(lines) if ln.startswith("RUN pip install --no-deps"))
    return lines[: end + 1]


def test_every_service_builds_from_the_repo_with_the_base_image_argument(compose):
    for name, svc in compose["services"].items():
        build = svc.get("build")
        assert build, f"service {name} has no build section (a pull would need a registry)"
        assert build["context"] == ".", name
        assert (REPO / build["dockerfile"]).is_file(), f"{name}: {build['dockerfile']} missing"
        assert build["args"]["BASE_IMAGE"] == "${BASE_IMAGE:-python:3.11-slim}", name


@pytest.mark.parametrize("folder", sorted(set(SERVICE_IMAGES.values())))
def test_dockerfile_base_argument_user_and_health(folder):
    text = dockerfile(folder)
    instructions = [ln.split()[0] for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    assert instructions[:2] == ["ARG", "FROM"], f"{folder}: ARG BASE_IMAGE must come before FROM"
    assert re.search(r"^ARG BASE_IMAGE=python:3\.11-slim$", text, re.M), folder
    assert re.search(r"^FROM \$\{BASE_IMAGE\}$", text, re.M), folder
    assert re.search(r"^USER hetslam$", text, re.M), f"{folder}: must not run as root"
    assert re.search(r"^HEALTHCHECK ", text, re.M), f"{folder}: no health check"


def test_dependency_layers_are_identical_in_every_image():
    """The dependency install is one cached layer for all images only if everything before it
    is the same instruction for instruction."""
    prefixes = {folder: shared_prefix(dockerfile(folder)) for folder in set(SERVICE_IMAGES.values())}
    first = prefixes["accel-worker"]
    assert any("pip install -r" in ln for ln in first), "no separate dependency install layer"
    for folder, prefix in prefixes.items():
        assert prefix == first, f"services/{folder}/Dockerfile differs from accel-worker's before the package install"
    # the source comes after the dependencies, so a code change does not reinstall them
    deps_at = next(i for i, ln in enumerate(first) if "pip install -r" in ln)
    src_at = next(i for i, ln in enumerate(first) if ln.startswith("COPY src"))
    assert deps_at < src_at


def test_every_service_has_an_init_and_no_fixed_name(compose):
    for name, svc in compose["services"].items():
        assert svc.get("init") is True, f"{name}: without init: true, `down` waits the kill timeout (Python as PID 1)"
        assert "container_name" not in svc, f"{name}: a fixed container name cannot scale"


def test_workers_scale_and_reach_the_router(compose):
    for name in ("accel-worker", "accel-worker-gpu", "accel-worker-fpga"):
        svc = compose["services"][name]
        assert "ports" not in svc, f"{name}: a published host port cannot scale"
        assert svc["environment"]["HETSLAM_WORKER_CONNECT"] == "tcp/router:7447"
        assert svc["depends_on"]["router"]["condition"] == "service_healthy"
        assert svc["ipc"] == "service:router", f"{name}: no shared memory with the router"
    assert compose["services"]["router"]["ipc"] == "shareable"


def test_gpu_and_fpga_workers_are_in_profiles_with_their_devices(compose):
    gpu = compose["services"]["accel-worker-gpu"]
    assert gpu["profiles"] == ["gpu"]
    (dev,) = gpu["deploy"]["resources"]["reservations"]["devices"]
    assert dev["driver"] == "nvidia" and dev["capabilities"] == ["gpu"]
    assert "cuda" in gpu["build"]["args"]["EXTRAS"].split(",")
    fpga = compose["services"]["accel-worker-fpga"]
    assert fpga["profiles"] == ["fpga"]
    assert fpga["devices"] and fpga["environment"]["HETSLAM_WORKER_BACKENDS"] == "fpga"
    assert compose["services"]["feed"]["profiles"] == ["feed"]
    default = [n for n, s in compose["services"].items() if not s.get("profiles")]
    assert sorted(default) == ["accel-worker", "api", "mapper", "router", "tracker"]


def test_the_store_is_a_named_volume_shared_by_mapper_and_api(compose):
    assert "store" in compose["volumes"]
    for name in ("mapper", "api"):
        assert "store:/data" in compose["services"][name]["volumes"], name
    assert compose["services"]["api"]["environment"]["HETSLAM_API_DB"] == compose["services"]["mapper"]["environment"]["HETSLAM_MAPPER_DB"]


def load_pyproject_deps():
    spec = importlib.util.spec_from_file_location("pyproject_deps", REPO / "docker" / "pyproject_deps.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_pyproject_deps_lists_core_and_extras():
    mod = load_pyproject_deps()
    data = {"project": {"dependencies": ["numpy>=1"], "optional-dependencies": {"services": ["eclipse-zenoh>=1.10"], "cuda": ["cupy"]}}}
    assert mod.requirements(data, []) == ["numpy>=1"]
    assert mod.requirements(data, ["services", "cuda"]) == ["numpy>=1", "eclipse-zenoh>=1.10", "cupy"]
    with pytest.raises(SystemExit, match="unknown extras"):
        mod.requirements(data, ["gpu"])


def test_zenoh_pin_matches_the_services_extra():
    """The images pin one Zenoh release; it must satisfy pyproject's requirement."""
    pin = re.search(r"^eclipse-zenoh==(\S+)$", (REPO / "docker" / "constraints.txt").read_text(), re.M).group(1)
    (req,) = [r for r in load_pyproject_deps().requirements(
        __import__("tomllib").loads((REPO / "pyproject.toml").read_text()), ["services"]) if r.startswith("eclipse-zenoh")]  # fmt: skip
    low = req.split(">=")[1]
    assert tuple(map(int, pin.split("."))) >= tuple(map(int, low.split("."))), (pin, req)


def compose_plugin() -> str | None:
    docker = shutil.which("docker")
    if docker is None:
        return None
    ok = subprocess.run([docker, "compose", "version"], capture_output=True).returncode == 0
    return docker if ok else None


@pytest.mark.parametrize("profiles", [[], ["gpu"], ["gpu", "fpga", "feed"]])
def test_docker_compose_config_is_clean(profiles):
    docker = compose_plugin()
    if docker is None:
        pytest.skip("no `docker compose` plugin here (docker/compose-plugin.sh installs one)")
    args = [docker, "compose", "-f", str(COMPOSE)] + [a for p in profiles for a in ("--profile", p)] + ["config", "-q"]
    r = subprocess.run(args, capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 0 and r.stderr == "", r.stderr
