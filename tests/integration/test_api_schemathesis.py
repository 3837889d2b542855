"""schemathesis (`--checks all`) against the API as a real uvicorn process, over a store holding a real
short run (the KITTI 07 subset's first 30 frames through router, worker, mapper and tracker), with a
bearer token, and /workers answered over Zenoh by the run's worker: zero 500s, zero schema
violations, every documented error body as documented. Bounded: a fixed seed and --max-examples
(about a minute here)."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest
from needs import import_or_skip

zenoh = import_or_skip("zenoh", "zenoh", "eclipse-zenoh (the 'services' extra) is not installed")
pytest.importorskip("fastapi", reason="fastapi (the 'services' extra) is not installed")
pytest.importorskip("schemathesis", reason="schemathesis (the 'test' extra) is not installed")
import httpx  # noqa: E402

from hetslam.services.feed import feed  # noqa: E402
from hetslam.services.topology import Topology  # noqa: E402
from hetslam.store import SqliteStore  # noqa: E402

pytestmark = pytest.mark.slow  # a real run is made first; about a minute in all

TOKEN = "schemathesis-token"
RUN = "kitti07"


@pytest.fixture(scope="module")
def api(kitti07, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("schemathesis")
    topo = Topology(tmp, workers=1, router_port=0, api_port=0, env={"HETSLAM_API_TOKEN": TOKEN})
    try:
        topo.start_router()
        topo.start_worker(0)
        topo.start_mapper()
        topo.start_tracker()
        session = topo.session()
        try:
            topo.wait_ready(120, session)
            s = feed(session, str(kitti07), RUN, rate="max", max_frames=30)
            assert s.states.get("OK", 0) >= 20, s.states
            time.sleep(1.0)  # the mapper's last updates reach the store
        finally:
            session.close()
        with SqliteStore(topo.db, readonly=True) as store:
            (run,) = store.list_runs()
            assert run.keyframes >= 2 and run.map_points > 100, run
        topo.start_api()  # read-only on the store, Zenoh client of the router (for /workers)
        base = topo.api_url
        deadline = time.monotonic() + 30
        while httpx.get(f"{base}/health", timeout=2).status_code != 200:
            assert time.monotonic() < deadline, "the API did not answer /health"
            time.sleep(0.2)
        yield topo, base
    finally:
        codes = topo.stop()
    assert codes.get("api") == 0, codes


def test_schemathesis_all_checks_pass(api, tmp_path):
    topo, base = api
    auth = {"Authorization": f"Bearer {TOKEN}"}
    assert httpx.get(f"{base}/runs").status_code == 401 and httpx.get(f"{base}/runs", headers=auth).status_code == 200
    assert httpx.get(f"{base}/workers", headers=auth, timeout=10).json()[0]["worker_id"] == "w0"
    cmd = [sys.executable, "-m", "schemathesis.cli", "run", f"{base}/openapi.json", "--checks", "all",
           "-H", f"Authorization: Bearer {TOKEN}", "--max-examples", "40", "--seed", "15", "--request-timeout", "30",
           "--no-color"]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=240, cwd=tmp_path)  # its .schemathesis/ cache there
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-6000:]
    assert "No issues found" in out or "passed" in out, out[-3000:]
    metrics = httpx.get(f"{base}/metrics", headers=auth).text
    server_errors = [line for line in metrics.splitlines() if line.startswith("hetslam_api_server_errors_total")]
    assert server_errors == ["hetslam_api_server_errors_total 0"], server_errors
    assert 'status="401"' in metrics  # schemathesis checked that the token is enforced


def test_results_are_fetched_with_the_token_of_the_environment(api, tmp_path, monkeypatch):
    from hetslam.services.results import fetch_outputs
    from hetslam.transport.errors import ServiceUnavailableError

    _, base = api
    monkeypatch.delenv("HETSLAM_API_TOKEN", raising=False)
    monkeypatch.delenv("HETSLAM_API_TOKEN_FILE", raising=False)
    with pytest.raises(ServiceUnavailableError, match="401.*HETSLAM_API_TOKEN"):
        fetch_outputs(base, RUN, tmp_path / "none", last_index=0, timeout_s=1)
    token_file = tmp_path / "api-token"
    token_file.write_text(TOKEN + "\n")
    monkeypatch.setenv("HETSLAM_API_TOKEN_FILE", str(token_file))
    files = fetch_outputs(base, RUN, tmp_path / "out", last_index=0, timeout_s=5)
    assert files["trajectory"].read_text().count("\n") >= 20 and files["map"].read_text().startswith("ply")
