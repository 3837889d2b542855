"""Response models (they make the OpenAPI schema say what each endpoint returns)."""

from __future__ import annotations

from pydantic import BaseModel, Field


class RunItem(BaseModel):
    run: str
    frames: int
    posed_frames: int
    keyframes: int
    map_points: int
    first_timestamp: float | None
    last_timestamp: float | None
    state: str | None
    updated_at: float


class PoseItem(BaseModel):
    frame_index: int
    timestamp: float
    state: str
    reason: str
    keyframe_id: int
    T_wc: list[list[float]] | None
    t: list[float] | None
    q_xyzw: list[float] | None


class TrajectoryJson(BaseModel):
    run: str
    keyframes: bool
    count: int
    poses: list[PoseItem]


class KeyframeItem(BaseModel):
    kf_id: int
    frame_index: int
    timestamp: float
    T_wc: list[list[float]]
    t: list[float]
    q_xyzw: list[float]


class KeyframesJson(BaseModel):
    run: str
    count: int
    keyframes: list[KeyframeItem]


class MapPointItem(BaseModel):
    id: int
    xyz: list[float]


class MapJson(BaseModel):
    run: str
    count: int
    points: list[MapPointItem]


class StatusJson(BaseModel):
    run: str
    state: str | None
    reason: str
    frames_seen: int
    frames_lost: int
    keyframes: int
    map_points: int
    last_frame_index: int
    timestamp: float | None
    updated_at: float | None
    source: str  # "tracker": as the tracker last reported; "store": counted from stored records
    frames_dropped: int = 0  # never tracked: a fresher frame replaced them (live input)
    keyframes_pending: int = 0  # sent to the mapper, not yet processed


class DeviceItem(BaseModel):
    backend: str
    name: str
    type: str
    slug: str
    vendor: str
    compute_units: int
    global_mem_bytes: int
    jobs: list[str]
    kernel_variant: str


class PoolView(BaseModel):
    """One tracker's worker pool's view of a worker (docs/protocol.md, "Checked workers")."""

    live: bool
    breaker: str  # closed | open | half_open
    quarantines: int
    open_s_left: float
    last_reason: str
    sent: int
    ok: int
    wrong: int  # answers that failed the checks
    timeouts: int
    lost: int
    errors: int
    bad_job: int


class WorkerItem(BaseModel):
    worker_id: str
    host: str
    pid: int
    status: str
    ops: list[str]
    concurrency: int
    queue_limit: int
    started_at: float
    devices: list[DeviceItem]
    jobs_served: int
    failures: int
    mean_job_ms: float
    in_flight: int
    rejected_busy: int
    served_by_op: dict[str, int]
    failed_by_code: dict[str, int]
    schemas: dict[str, str]
    quarantined: bool = Field(False, description="some tracker's pool holds this worker's circuit breaker open or half-open")
    pool: dict[str, PoolView] = Field(default_factory=dict, description="per tracker id: that pool's view of the worker")


class HealthJson(BaseModel):
    status: str
    store: str  # "readable" (a store that cannot be read answers 500); never its path
    runs: int
    zenoh: str
    restarts: dict[str, int] | None = Field(None, description="restarts per service under a supervisor (`hetslam up`); "
                                                          "null when none answers")


class ErrorJson(BaseModel):
    """The body of every error the API answers itself (401, 404, 500, 503); 422 bodies are FastAPI's
    validation errors (HTTPValidationError in the schema)."""

    detail: str


ERROR_DESCRIPTIONS = {
    401: "no bearer token, or a wrong one (only when the API has a token: HETSLAM_API_TOKEN)",
    404: "unknown run",
    500: "internal error (the store cannot be read); counted in /metrics",
    501: "format=rosbag2 on an API host without the ros extra (the detail names the pip install)",
    503: "no Zenoh session: the API was started without --connect",
}


def error_responses(*codes: int, json_only: bool = False) -> dict:
    """`responses=` for a route: each code with the ErrorJson body it really returns. FastAPI files a
    response model under the route's own media type; a text route (/metrics) passes json_only and gets
    the schema by reference under application/json (ErrorJson is in the schema through other routes)."""
    if json_only:
        schema = {"$ref": "#/components/schemas/ErrorJson"}
        return {c: {"description": ERROR_DESCRIPTIONS[c], "content": {"application/json": {"schema": schema}}} for c in codes}
    return {c: {"model": ErrorJson, "description": ERROR_DESCRIPTIONS[c]} for c in codes}
