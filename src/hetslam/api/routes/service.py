"""GET /workers, /health, /metrics. /health is on `open_router`: it stays open when the API has a
token (a liveness probe holds none), and says nothing a stranger should learn (no file paths)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Request
from fastapi.responses import PlainTextResponse

from hetslam.api.deps import get_store, get_workers_source
from hetslam.api.metrics import render_metrics
from hetslam.api.models import HealthJson, WorkerItem, error_responses
from hetslam.store import SqliteStore

router = APIRouter(tags=["service"])
open_router = APIRouter(tags=["service"])


@router.get("/workers", response_model=list[WorkerItem], summary="accel workers: devices, jobs served, failures, mean job time",
            responses=error_responses(500, 503))  # fmt: skip
def workers(source=Depends(get_workers_source)):
    return source()


@open_router.get("/health", response_model=HealthJson, summary="liveness: the store is readable (no token needed)",
                 responses=error_responses(500))  # fmt: skip
def health(request: Request, store: Annotated[SqliteStore, Depends(get_store)]):
    # a plain def (thread pool): the supervisor's restart counters are a Zenoh query
    runs, _ = store.store_version()  # a store that cannot be read fails here with a 500
    source = request.app.state.workers_source
    zenoh = "configured" if source is not None else "not configured"
    restarts = source.restarts() if hasattr(source, "restarts") else None  # a supervisor's counters, if one runs
    return HealthJson(status="ok", store="readable", runs=runs, zenoh=zenoh, restarts=restarts)


@router.get("/metrics", response_class=PlainTextResponse, summary="Prometheus text exposition",
            responses=error_responses(500, json_only=True))  # fmt: skip
async def metrics(request: Request, store: Annotated[SqliteStore, Depends(get_store)]):
    return PlainTextResponse(render_metrics(request.app, store), media_type="text/plain; version=0.0.4; charset=utf-8")
