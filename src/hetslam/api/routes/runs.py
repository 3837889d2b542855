"""GET /runs and /runs/{run}/trajectory | keyframes | map | status."""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Depends, HTTPException, Path, Query
from fastapi.responses import PlainTextResponse, Response

from hetslam.api.deps import get_store, require_run
from hetslam.api.formats import pose_json, trajectory_text
from hetslam.api.models import KeyframesJson, MapJson, RunItem, StatusJson, TrajectoryJson
from hetslam.io.ply import ply_text
from hetslam.store import SqliteStore

router = APIRouter(prefix="/runs", tags=["runs"])
RunName = Annotated[str, Path(min_length=1, max_length=200, pattern=r"^[A-Za-z0-9_.\-:+=@]+$", description="run name")]
StoreDep = Annotated[SqliteStore, Depends(get_store)]


@router.get("", response_model=list[RunItem], summary="every run in the store")
def list_runs(store: StoreDep):
    return [RunItem(**vars(r)) for r in store.list_runs()]


def _check_window(t0: float | None, t1: float | None) -> None:
    if t0 is not None and t1 is not None and t0 > t1:
        raise HTTPException(status_code=422, detail=f"t0 ({t0}) is after t1 ({t1})")


@router.get(
    "/{run}/trajectory",
    summary="camera poses T_wc of a run",
    response_model=TrajectoryJson,
    responses={200: {"content": {"text/plain": {}, "application/x-mcap": {}},
                      "description": "tum | kitti | euroc text, JSON, or a rosbag2 MCAP file (docs/ros.md)"}},
)
def trajectory(
    store: StoreDep,
    run: RunName,
    format: Annotated[Literal["tum", "kitti", "euroc", "json", "rosbag2"],
                      Query(description="tum | kitti | euroc | json | rosbag2 (an MCAP file: /tf, PoseStamped, Path, "
                                        "the map as PointCloud2; needs the ros extra)")] = "tum",
    keyframes: Annotated[bool, Query(description="keyframe poses (after BA) instead of every frame's")] = False,
    t0: Annotated[float | None, Query(description="first timestamp (s), inclusive", allow_inf_nan=False)] = None,
    t1: Annotated[float | None, Query(description="last timestamp (s), inclusive", allow_inf_nan=False)] = None,
    limit: Annotated[int | None, Query(ge=1, le=10_000_000)] = None,
    offset: Annotated[int, Query(ge=0)] = 0,
    all_frames: Annotated[bool, Query(description="json only: include frames without a pose, with state and reason")] = False,
    raw: Annotated[bool, Query(description="the tracker's poses as it published them, instead of each frame placed on "
                                           "its reference keyframe's latest pose (after local BA)")] = False,
):
    require_run(store, run)
    _check_window(t0, t1)
    if keyframes:
        kfs = store.keyframes(run, t0, t1, limit, offset)
        stamps, poses = [k.timestamp for k in kfs], [k.T_wc for k in kfs]
        items = [dict(frame_index=k.frame_index, timestamp=k.timestamp, state="OK", reason="", keyframe_id=k.kf_id, **pose_json(k.T_wc)) for k in kfs]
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
        return TrajectoryJson(run=run, keyframes=keyframes, count=len(items), poses=items)
    if format == "rosbag2":
        return _rosbag2_response(store, run, stamps, poses)
    return PlainTextResponse(trajectory_text(format, stamps, poses))


def _rosbag2_response(store: SqliteStore, run: str, stamps, poses) -> Response:
    from hetslam.ros.extra import ros_extra_missing, INSTALL

    if ros_extra_missing():
        raise HTTPException(status_code=501, detail=f"format=rosbag2 needs the ros extra on the API's host: {INSTALL}")
    from hetslam.ros.bag_output import rosbag2_mcap_bytes

    _, xyz = store.map_points(run)
    return Response(rosbag2_mcap_bytes(run, stamps, poses, xyz), media_type="application/x-mcap",
                    headers={"Content-Disposition": f'attachment; filename="{run}.mcap"'})


@router.get("/{run}/keyframes", response_model=KeyframesJson, summary="keyframes with their latest poses")
def keyframes(
    store: StoreDep,
    run: RunName,
    t0: Annotated[float | None, Query(allow_inf_nan=False)] = None,
    t1: Annotated[float | None, Query(allow_inf_nan=False)] = None,
    limit: Annotated[int | None, Query(ge=1)] = None,
    offset: Annotated[int, Query(ge=0)] = 0,
):
    require_run(store, run)
    _check_window(t0, t1)
    kfs = store.keyframes(run, t0, t1, limit, offset)
    items = [dict(kf_id=k.kf_id, frame_index=k.frame_index, timestamp=k.timestamp, **pose_json(k.T_wc)) for k in kfs]
    return KeyframesJson(run=run, count=len(items), keyframes=items)


@router.get(
    "/{run}/map",
    response_model=MapJson,
    summary="map points (world frame)",
    responses={200: {"content": {"application/x-ply": {}}, "description": "PLY (ascii) or JSON"}},
)
def map_points(store: StoreDep, run: RunName, format: Annotated[Literal["ply", "json"], Query()] = "json"):
    require_run(store, run)
    ids, xyz = store.map_points(run)
    if format == "ply":
        return Response(ply_text(ids, xyz), media_type="application/x-ply")
    return MapJson(run=run, count=len(ids), points=[{"id": int(i), "xyz": p.tolist()} for i, p in zip(ids, xyz)])


@router.get("/{run}/status", response_model=StatusJson, summary="tracking state and why; frames, lost, keyframes, points")
def status(store: StoreDep, run: RunName):
    require_run(store, run)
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
