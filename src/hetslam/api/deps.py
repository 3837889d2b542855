"""Dependencies injected into the routes (tests override them with app.dependency_overrides)."""

from __future__ import annotations

from fastapi import HTTPException, Request

from hetslam.store import SqliteStore


async def get_store(request: Request) -> SqliteStore:
    # async: FastAPI runs a plain def dependency in its thread pool, a hop per request for a lookup
    return request.app.state.store


def get_workers_source(request: Request):
    """A callable -> list of worker dicts (hetslam.services.directory.capabilities_to_dict)."""
    source = request.app.state.workers_source
    if source is None:
        raise HTTPException(status_code=503, detail="no Zenoh session: this API was started without --connect")
    return source


def require_run(store: SqliteStore, run: str) -> None:
    if not store.has_run(run):
        raise HTTPException(status_code=404, detail=f"unknown run {run!r}")
