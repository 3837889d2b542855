"""The REST API's bounds and guards (FastAPI TestClient over a real SQLite store): the optional bearer
token (401 with WWW-Authenticate, /health open and without paths), bounded query values (422 with
the documented body, never a 500), unhandled errors answered as counted JSON 500s, every error in
the OpenAPI schema, and /map built once per store version however many ask at once."""

from __future__ import annotations

import threading

import numpy as np
import pytest

pytest.importorskip("fastapi", reason="fastapi (the 'services' extra) is not installed")
pytest.importorskip("httpx", reason="httpx (the 'test' extra) is needed by fastapi.testclient")
from fastapi.testclient import TestClient  # noqa: E402

from hetslam.api import create_app  # noqa: E402
from hetslam.api.__main__ import ApiConfig  # noqa: E402
from hetslam.services.config import load_config  # noqa: E402
from hetslam.store import PoseRecord, SqliteStore  # noqa: E402
from hetslam.transport.errors import ServiceConfigError  # noqa: E402

TOKEN = "s3cret-token"


def _T(x: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = [x, 0.0, 0.0]
    return T


@pytest.fixture()
def db(tmp_path):
    path = tmp_path / "runs.db"
    with SqliteStore(path) as s:
        s.put_poses("r", [PoseRecord(i, i / 10, _T(i), "OK") for i in range(5)])
        s.put_map_points("r", np.arange(300), np.random.default_rng(0).normal(size=(300, 3)))
    return path


@pytest.fixture()
def store(db):
    s = SqliteStore(db, readonly=True)
    yield s
    s.close()


def test_token_guards_every_route_but_health(store, tmp_path):
    with TestClient(create_app(store, token=TOKEN)) as c:
        for url in ("/runs", "/runs/r/trajectory", "/runs/r/map", "/runs/r/status", "/runs/r/keyframes", "/metrics", "/workers"):
            r = c.get(url)
            assert r.status_code == 401, (url, r.status_code)
            assert r.headers["www-authenticate"].startswith("Bearer") and "bearer token" in r.json()["detail"]
            bad = c.get(url, headers={"Authorization": "Bearer wrong"})
            assert bad.status_code == 401 and 'error="invalid_token"' in bad.headers["www-authenticate"]
        ok = {"Authorization": f"Bearer {TOKEN}"}
        assert c.get("/runs", headers=ok).status_code == 200
        assert c.get("/runs/r/map", headers=ok).json()["count"] == 300
        assert c.get("/workers", headers=ok).status_code == 503  # past the token: no Zenoh session here
        h = c.get("/health")
        assert h.status_code == 200 and h.json() == {"status": "ok", "store": "readable", "runs": 1, "zenoh": "not configured", "restarts": None}
        assert str(tmp_path) not in h.text and "runs.db" not in h.text
        text = c.get("/metrics", headers=ok).text
        assert 'hetslam_api_requests_total{route="/runs",method="GET",status="401"} 2' in text
        spec = c.get("/openapi.json").json()
        assert spec["components"]["securitySchemes"]["HTTPBearer"]["scheme"] == "bearer"
        assert "401" in spec["paths"]["/runs/{run}/map"]["get"]["responses"]
        assert "security" not in spec["paths"]["/health"]["get"] and "401" not in spec["paths"]["/health"]["get"]["responses"]
    with TestClient(create_app(store)) as c:  # no token: open, and the schema declares no security
        assert c.get("/runs").status_code == 200
        assert "securitySchemes" not in c.get("/openapi.json").json().get("components", {})


def test_token_from_environment_or_file(tmp_path):
    cfg = load_config(ApiConfig, None, "HETSLAM_API_", {}, environ={"HETSLAM_API_TOKEN": TOKEN})
    assert cfg.bearer_token() == TOKEN
    f = tmp_path / "api-token"
    f.write_text(TOKEN + "\n")
    cfg = load_config(ApiConfig, None, "HETSLAM_API_", {}, environ={"HETSLAM_API_TOKEN_FILE": str(f)})
    assert cfg.bearer_token() == TOKEN
    assert load_config(ApiConfig, None, "HETSLAM_API_", {}, environ={}).bearer_token() is None
    (tmp_path / "empty").write_text("\n")
    for env in ({"HETSLAM_API_TOKEN_FILE": str(tmp_path / "empty")}, {"HETSLAM_API_TOKEN_FILE": str(tmp_path / "none")},
                {"HETSLAM_API_TOKEN": "a", "HETSLAM_API_TOKEN_FILE": str(f)}):  # fmt: skip
        with pytest.raises(ServiceConfigError, match="token"):
            load_config(ApiConfig, None, "HETSLAM_API_", {}, environ=env).bearer_token()


@pytest.mark.parametrize("params", [
    {"limit": 2**63}, {"limit": 10**30}, {"offset": 2**63}, {"offset": 10**30}, {"offset": -1}, {"limit": 0},
    {"t0": 1e300}, {"t1": -1e300}, {"t0": "inf"},
])  # fmt: skip
@pytest.mark.parametrize("url", ["/runs/r/trajectory", "/runs/r/keyframes"])
def test_huge_or_bad_query_values_are_422_with_the_documented_body(store, url, params):
    with TestClient(create_app(store), raise_server_exceptions=False) as c:
        r = c.get(url, params=params)
        assert r.status_code == 422, (url, params, r.status_code, r.text)
        (err,) = r.json()["detail"]  # FastAPI's HTTPValidationError: a list of {loc, msg, type}
        assert err["loc"][0] == "query" and isinstance(err["msg"], str) and isinstance(err["type"], str)


def test_every_route_documents_the_errors_it_answers(store):
    with TestClient(create_app(store, token=TOKEN)) as c:
        spec = c.get("/openapi.json").json()
    ref = "#/components/schemas/ErrorJson"
    for path, ops in spec["paths"].items():
        responses = ops["get"]["responses"]
        assert "500" in responses, path
        assert responses["500"]["content"]["application/json"]["schema"]["$ref"] == ref, path
        if "{run}" in path:
            assert responses["404"]["content"]["application/json"]["schema"]["$ref"] == ref, path
            assert responses["422"]["content"]["application/json"]["schema"]["$ref"].endswith("HTTPValidationError"), path
    assert "503" in spec["paths"]["/workers"]["get"]["responses"]


def test_unhandled_errors_are_json_500s_counted_in_metrics(store):
    app = create_app(store)

    def broken():
        raise RuntimeError("a bug")

    app.state.workers_source = broken  # /workers calls it: an unhandled exception
    with TestClient(app, raise_server_exceptions=False) as c:
        for _ in range(2):
            r = c.get("/workers")
            assert r.status_code == 500 and r.json() == {"detail": "internal error (RuntimeError)"}
        text = c.get("/metrics").text
    assert 'hetslam_api_requests_total{route="/workers",method="GET",status="500"} 2' in text
    assert "hetslam_api_server_errors_total 2" in text


def test_map_is_built_once_per_version_for_concurrent_queries(db):
    store = SqliteStore(db, readonly=True)
    calls = []
    real = store.map_points

    def counted(run):
        calls.append(run)
        return real(run)

    store.map_points = counted
    app = create_app(store)
    with TestClient(app) as c:
        bodies = []

        def get():
            bodies.append(c.get("/runs/r/map").json())

        threads = [threading.Thread(target=get) for _ in range(16)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert len(bodies) == 16 and all(b == bodies[0] for b in bodies) and bodies[0]["count"] == 300
        assert calls == ["r"]  # one build for all sixteen
        with SqliteStore(db) as writer:  # a write moves the run's version: the next query rebuilds
            writer.put_map_points("r", [1000], [[1.0, 2.0, 3.0]])
        assert c.get("/runs/r/map").json()["count"] == 301 and calls == ["r", "r"]
        assert c.get("/runs/r/map?format=ply").text.count("\n") == 301 + 9
    store.close()


def test_response_cache_is_bounded_and_a_failed_build_leaves_nothing():
    from hetslam.api.response_cache import ResponseCache

    cache = ResponseCache(max_entries=3, max_bytes=100)
    for i in range(10):
        assert cache.get(i, lambda i=i: (b"x" * 30, "text/plain")) == (b"x" * 30, "text/plain")
    st = cache.stats()
    assert st["entries"] == 3 and st["bytes"] == 90 and st["builds"] == 10
    assert cache.get(9, lambda: (b"other", "text/plain"))[0] == b"x" * 30  # a hit: not built again
    assert cache.get("big", lambda: (b"y" * 500, "text/plain"))[0] == b"y" * 500  # served, not kept
    assert cache.stats()["bytes"] <= 100

    def fail():
        raise RuntimeError("store down")

    with pytest.raises(RuntimeError):
        cache.get("k", fail)
    assert cache._building == {} and cache.get("k", lambda: (b"ok", "text/plain"))[0] == b"ok"
