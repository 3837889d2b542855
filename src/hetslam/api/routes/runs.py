"""GET /runs and /runs/{run}/trajectory | keyframes | map | status.

The routes are coroutines: a cached answer is one indexed SQLite read (microseconds), cheaper than the
thread-pool hop a plain def costs per request; a build (a few ms for thousands of points) then runs
on the event loop, once per version. Bodies are served from the app's ResponseCache keyed on the request and the run's version in the
store (SqliteStore.run_version: every write moves it), so concurrent queries of one map build it once
and a finished run's map is built once at all. Every query value is bounded (422, never a 500 from
SQLite's 64-bit integers), and every error a route answers is in its `responses` with its body. A
window with t0 after t1 is empty (200, no rows), not an error: no schema can say "t0 <= t1", so a 422
for it would be a rejection of a request the schema allows.
"""

from __future__ import annotations

import json
from typing import Annotated, Literal

from fastapi import APIRouter, Depends, HTTPException, Path, Query, Request
from fastapi.responses import Response
from starlette.concurrency import run_in_threadpool

from hetslam.api.deps import get_store
from hetslam.api.formats import pose_json, trajectory_text
from hetslam.api.models import KeyframesJson, MapJson, RunItem, StatusJson, TrajectoryJson, error_responses
from hetslam.io.ply import ply_text
from hetslam.store import SqliteStore

router = APIRouter(prefix="/runs", tags=["runs"])
RunName = Annotated[str, Path(min_length=1, max_length=200, pattern=r"^[A-Za-z0-9_.\-:+=@]+$", description="run name")]
StoreDep = Annotated[SqliteStore, Depends(get_store)]
MAX_ROWS = 10_000_000  # limit and offset: far above any run, far below SQLite's 2**63
MAX_ABS_TIME_S = 1e15  # timestamps (s): any clock, absurd values refused before SQLite sees them
Limit = Annotated[int | None, Query(ge=1, le=MAX_ROWS, description=f"at most this many rows (1-{MAX_ROWS})")]
Offset = Annotated[int, Query(ge=0, le=MAX_ROWS, description=f"rows to skip first (0-{MAX_ROWS})")]
T0 = Annotated[float | None, Query(ge=-MAX_ABS_TIME_S, le=MAX_ABS_TIME_S, allow_inf_nan=False,
                                   description="first timestamp (s), inclusive")]  # fmt: skip
T1 = Annotated[float | None, Query(ge=-MAX_ABS_TIME_S, le=MAX_ABS_TIME_S, allow_inf_nan=False,
                                   description="last timestamp (s), inclusive")]  # fmt: skip
JSON = "application/json"
RUN_ERRORS = error_responses(404, 500)


def _run_version(store: SqliteStore, run: str) -> tuple[float, int]:
    version = store.run_version(run)
    if version is None:
        raise HTTPException(status_code=404, detail=f"unknown run {run!r}")
    return version


def _cached(request: Request, version, build) -> Response:
    """build() -> (body bytes, media type), once per (path, query, version) while cached."""
    key = (request.url.path, str(request.url.query), version)
    body, media = request.app.state.response_cache.get(key, build)
    return Response(body, media_type=media)


@router.get("", response_model=list[RunItem], summary="every run in the store", responses=error_responses(500))
async def list_runs(request: Request, store: StoreDep):
    def build():
        items = [RunItem(**vars(r)).model_dump(mode="json") for r in store.list_runs()]
        return json.dumps(items).encode(), JSON

    return _cached(request, ("store", store.store_version()), build)


@router.get(
    "/{run}/trajectory",
    summary="camera poses T_wc of a run",
    response_model=TrajectoryJson,
    responses={200: {"content": {"text/plain": {}, "application/x-mcap": {}},
                     "description": "tum | kitti | euroc text, JSON, or a rosbag2 MCAP file (docs/ros.md)"},
               **RUN_ERRORS, **error_responses(501)},
)
async def trajectory(
    request: Request,
    store: StoreDep,
    run: RunName,
    format: Annotated[Literal["tum", "kitti", "euroc", "json", "rosbag2"],
                      Query(description="tum | kitti | euroc | json | rosbag2 (an MCAP file: /tf, PoseStamped, Path, "
                                        "the map as PointCloud2; needs the ros extra)")] = "tum",
    keyframes: Annotated[bool, Query(description="keyframe poses (after BA) instead of every frame's")] = False,
    t0: T0 = None,
    t1: T1 = None,
    limit: Limit = None,
    offset: Offset = 0,
    all_frames: Annotated[bool, Query(description="json only: include frames without a pose, with state and reason")] = False,
    raw: Annotated[bool, Query(description="the tracker's poses as it published them, instead of each frame placed on "
                                           "its reference keyframe's latest pose (after local BA)")] = False,
):
    version = _run_version(store, run)
    if format == "rosbag2":  # a file download: not cached (rare), built off the event loop
        return await run_in_threadpool(_rosbag2_download, store, run, keyframes, raw, t0, t1, limit, offset)

    def build():
        if keyframes:
            kfs = store.keyframes(run, t0, t1, limit, offset)
            stamps, poses = [k.timestamp for k in kfs], [k.T_wc for k in kfs]
            items = [dict(frame_index=k.frame_index, timestamp=k.timestamp, state="OK", reason="", keyframe_id=k.kf_id,
                          **pose_json(k.T_wc)) for k in kfs]  # fmt: skip
        else:
            read = store.poses if raw else store.trajectory
            recs = read(run, t0, t1, limit, offset, posed_only=not (all_frames and format == "json"))
            stamps, poses = [p.timestamp for p in recs], [p.T_wc for p in recs]
            items = [
                dict(frame_index=p.frame_index, timestamp=p.timestamp, state=p.state, reason=p.reason, keyframe_id=p.keyframe_id,
                     **(pose_json(p.T_wc) if p.T_wc is not None else {"T_wc": None, "t": None, "q_xyzw": None}))
                for p in recs
            ]  # fmt: skip
        if format == "json":
            return TrajectoryJson(run=run, keyframes=keyframes, count=len(items), poses=items).model_dump_json().encode(), JSON
        return trajectory_text(format, stamps, poses).encode(), "text/plain; charset=utf-8"

    return _cached(request, version, build)


def _rosbag2_download(store: SqliteStore, run: str, keyframes: bool, raw: bool, t0, t1, limit, offset) -> Response:
    if keyframes:
        kfs = store.keyframes(run, t0, t1, limit, offset)
        return _rosbag2_response(store, run, [k.timestamp for k in kfs], [k.T_wc for k in kfs])
    recs = (store.poses if raw else store.trajectory)(run, t0, t1, limit, offset, posed_only=True)
    return _rosbag2_response(store, run, [p.timestamp for p in recs], [p.T_wc for p in recs])


def _rosbag2_response(store: SqliteStore, run: str, stamps, poses) -> Response:
    from hetslam.ros.extra import ros_extra_missing, INSTALL

    if ros_extra_missing():
        raise HTTPException(status_code=501, detail=f"format=rosbag2 needs the ros extra on the API's host: {INSTALL}")
    from hetslam.ros.bag_output import rosbag2_mcap_bytes

    _, xyz = store.map_points(run)
    return Response(rosbag2_mcap_bytes(run, stamps, poses, xyz), media_type="application/x-mcap",
                    headers={"Content-Disposition": f'attachment; filename="{run}.mcap"'})


@router.get("/{run}/keyframes", response_model=KeyframesJson, summary="keyframes with their latest poses", responses=RUN_ERRORS)
async def keyframes(request: Request, store: StoreDep, run: RunName, t0: T0 = None, t1: T1 = None, limit: Limit = None,
              offset: Offset = 0):  # fmt: skip
    version = _run_version(store, run)

    def build():
        kfs = store.keyframes(run, t0, t1, limit, offset)
        items = [dict(kf_id=k.kf_id, frame_index=k.frame_index, timestamp=k.timestamp, **pose_json(k.T_wc)) for k in kfs]
        return KeyframesJson(run=run, count=len(items), keyframes=items).model_dump_json().encode(), JSON

    return _cached(request, version, build)


@router.get(
    "/{run}/map",
    response_model=MapJson,
    summary="map points (world frame)",
    responses={200: {"content": {"application/x-ply": {}}, "description": "PLY (ascii) or JSON"}, **RUN_ERRORS},
)
async def map_points(request: Request, store: StoreDep, run: RunName, format: Annotated[Literal["ply", "json"], Query()] = "json"):
    version = _run_version(store, run)

    def build():
        ids, xyz = store.map_points(run)
        if format == "ply":
            return ply_text(ids, xyz).encode(), "application/x-ply"
        return _map_json(run, ids, xyz), JSON

    return _cached(request, version, build)


def _map_json(run: str, ids, xyz) -> bytes:
    """MapJson's body without a pydantic object per point (thousands of them); the same JSON."""
    points = [{"id": i, "xyz": p} for i, p in zip(ids.tolist(), xyz.tolist())]
    return json.dumps({"run": run, "count": len(points), "points": points}, allow_nan=False).encode()


@router.get("/{run}/status", response_model=StatusJson, summary="tracking state and why; frames, lost, keyframes, points",
            responses=RUN_ERRORS)  # fmt: skip
async def status(request: Request, store: StoreDep, run: RunName):
    version = _run_version(store, run)

    def build():
        return _status(store, run).model_dump_json().encode(), JSON

    return _cached(request, version, build)


def _status(store: SqliteStore, run: str) -> StatusJson:
    st = store.status(run)
    if st is not None:
        return StatusJson(**{k: v for k, v in vars(st).items()}, source="tracker")
    # no status message stored (yet): count what the store has
    recs = store.poses(run, posed_only=False)
    (summary,) = [s for s in store.list_runs() if s.run == run]
    last = recs[-1] if recs else None
    return StatusJson(
        run=run, state=last.state if last else None, reason=last.reason if last else "", frames_seen=len(recs),
        frames_lost=sum(p.state == "LOST" for p in recs), keyframes=summary.keyframes, map_points=summary.map_points,
        last_frame_index=last.frame_index if last else -1, timestamp=last.timestamp if last else None,
        updated_at=summary.updated_at, source="store",
    )  # fmt: skip
