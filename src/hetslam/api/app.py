"""The REST API app factory. The store (and optionally a source of worker descriptions) is
injected, so the same app serves a real deployment and a test's synthetic store."""

from __future__ import annotations

from collections.abc import Callable

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse

from hetslam.api.metrics import RequestCounter
from hetslam.api.routes import runs, service
from hetslam.errors import HetslamError
from hetslam.store import SqliteStore, StoreError

API_VERSION = "1"


def create_app(store: SqliteStore, workers_source: Callable[[], list[dict]] | None = None) -> FastAPI:
    """store: the run store to read. workers_source: () -> list of worker dicts (see
    hetslam.api.workers.ZenohWorkers); None makes /workers answer 503."""
    app = FastAPI(
        title="hetslam",
        version=API_VERSION,
        description="Trajectories, keyframes, maps and status of hetslam runs; the accelerator worker pool.",
    )
    app.state.store = store
    app.state.workers_source = workers_source
    app.state.request_counter = RequestCounter()

    @app.middleware("http")
    async def count_requests(request: Request, call_next):
        response = await call_next(request)
        route = request.scope.get("route")
        app.state.request_counter.add(getattr(route, "path", "unmatched"), request.method, response.status_code)
        return response

    @app.exception_handler(StoreError)
    async def store_error(_request: Request, exc: StoreError):
        return JSONResponse(status_code=500, content={"detail": f"store error: {exc}"})

    @app.exception_handler(HetslamError)
    async def hetslam_error(_request: Request, exc: HetslamError):
        return JSONResponse(status_code=400, content={"detail": str(exc)})

    app.include_router(runs.router)
    app.include_router(service.router)
    return app
