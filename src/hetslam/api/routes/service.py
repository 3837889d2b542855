"""GET /workers, /health, /metrics."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Request
from fastapi.responses import PlainTextResponse

from hetslam.api.deps import get_store, get_workers_source
from hetslam.api.metrics import render_metrics
from hetslam.api.models import HealthJson, WorkerItem
from hetslam.store import SqliteStore

router = APIRouter(tags=["service"])


@router.get("/workers", response_model=list[WorkerItem], summary="accel workers: devices, jobs served, failures, mean job time")
def workers(source=Depends(get_workers_source)):
    return source()


@router.get("/health", response_model=HealthJson)
def health(request: Request, store: Annotated[SqliteStore, Depends(get_store)]):
    runs = len(store.list_runs())  # a store that cannot be read fails here with a 500
    source = request.app.state.workers_source
    zenoh = "configured" if source is not None else "not configured"
    restarts = source.restarts() if hasattr(source, "restarts") else None  # a supervisor's counters, if one runs
    return HealthJson(status="ok", store=str(store.path), runs=runs, zenoh=zenoh, restarts=restarts)


@router.get("/metrics", response_class=PlainTextResponse, summary="Prometheus text exposition")
def metrics(request: Request, store: Annotated[SqliteStore, Depends(get_store)]):
    return PlainTextResponse(render_metrics(request.app, store), media_type="text/plain; version=0.0.4; charset=utf-8")
