"""The REST API app factory. The store (and optionally a source of worker descriptions) is
injected, so the same app serves a real deployment and a test's synthetic store."""

from __future__ import annotations

import json
import logging
from collections.abc import Callable

from fastapi import Depends, FastAPI, Request
from fastapi.responses import JSONResponse

from hetslam.api.auth import bearer_dependency
from hetslam.api.metrics import RequestCounter
from hetslam.api.models import error_responses
from hetslam.api.response_cache import ResponseCache
from hetslam.api.routes import runs, service
from hetslam.errors import HetslamError
from hetslam.store import SqliteStore, StoreError

API_VERSION = "1"
log = logging.getLogger("hetslam.api")


class CountRequests:
    """ASGI middleware: every response counted by (route template, method, status), and an exception
    that escaped the app answered as a JSON 500 and counted too (a BaseHTTPMiddleware or the
    app's exception handlers would let it pass uncounted to the server's error middleware)."""

    def __init__(self, app, counter: RequestCounter):
        self.app, self.counter = app, counter

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        status = {"code": None}

        async def send_counted(message):
            if message["type"] == "http.response.start":
                status["code"] = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, send_counted)
        except Exception as exc:
            log.exception("unhandled error on %s %s: %r", scope.get("method"), scope.get("path"), exc)
            if status["code"] is not None:  # the response had begun: nothing left to answer with
                self._count(scope, 500)
                raise
            status["code"] = 500
            body = json.dumps({"detail": f"internal error ({type(exc).__name__})"}).encode()
            await send({"type": "http.response.start", "status": 500,
                        "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]})  # fmt: skip
            await send({"type": "http.response.body", "body": body})
        self._count(scope, status["code"] or 500)

    def _count(self, scope, code: int) -> None:
        route = scope.get("route")
        self.counter.add(getattr(route, "path", "unmatched"), scope.get("method", "?"), code)


def create_app(store: SqliteStore, workers_source: Callable[[], list[dict]] | None = None,
               token: str | None = None) -> FastAPI:  # fmt: skip
    """store: the run store to read. workers_source: () -> list of worker dicts (see
    hetslam.api.workers.ZenohWorkers); None makes /workers answer 503. token: when given, every route
    but /health needs `Authorization: Bearer <token>` (hetslam.api.auth)."""
    app = FastAPI(
        title="hetslam",
        version=API_VERSION,
        description="Trajectories, keyframes, maps and status of hetslam runs; the accelerator worker pool.",
    )
    app.state.store = store
    app.state.workers_source = workers_source
    app.state.request_counter = RequestCounter()
    app.state.response_cache = ResponseCache()
    app.add_middleware(CountRequests, counter=app.state.request_counter)

    @app.exception_handler(StoreError)
    async def store_error(request: Request, exc: StoreError):
        # the detail names files: logged, not answered
        log.error("store error on %s: %s", request.url.path, exc)
        return JSONResponse(status_code=500, content={"detail": "store error: the run store cannot be read"})

    @app.exception_handler(HetslamError)
    async def hetslam_error(_request: Request, exc: HetslamError):
        return JSONResponse(status_code=400, content={"detail": str(exc)})

    guarded = {"dependencies": [Depends(bearer_dependency(token))], "responses": error_responses(401, json_only=True)} if token else {}
    app.include_router(runs.router, **guarded)
    app.include_router(service.open_router)
    app.include_router(service.router, **guarded)
    return app
