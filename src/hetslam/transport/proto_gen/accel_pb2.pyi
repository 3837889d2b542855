from hetslam.transport.proto_gen import common_pb2 as _common_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class NormalizeJob(_message.Message):
    __slots__ = ("points1", "points2")
    POINTS1_FIELD_NUMBER: _ClassVar[int]
    POINTS2_FIELD_NUMBER: _ClassVar[int]
    points1: _common_pb2.Array
    points2: _common_pb2.Array
    def __init__(self, points1: _Optional[_Union[_common_pb2.Array, _Mapping]] = ..., points2: _Optional[_Union[_common_pb2.Array, _Mapping]] = ...) -> None: ...

class RansacJob(_message.Message):
    __slots__ = ("x1", "x2", "iterations", "sigma", "sample_sets", "seed")
    X1_FIELD_NUMBER: _ClassVar[int]
    X2_FIELD_NUMBER: _ClassVar[int]
    ITERATIONS_FIELD_NUMBER: _ClassVar[int]
    SIGMA_FIELD_NUMBER: _ClassVar[int]
    SAMPLE_SETS_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    x1: _common_pb2.Array
    x2: _common_pb2.Array
    iterations: int
    sigma: float
    sample_sets: _common_pb2.Array
    seed: int
    def __init__(self, x1: _Optional[_Union[_common_pb2.Array, _Mapping]] = ..., x2: _Optional[_Union[_common_pb2.Array, _Mapping]] = ..., iterations: _Optional[int] = ..., sigma: _Optional[float] = ..., sample_sets: _Optional[_Union[_common_pb2.Array, _Mapping]] = ..., seed: _Optional[int] = ...) -> None: ...

class OrbJob(_message.Message):
    __slots__ = ("image", "n_features", "scale_factor", "n_levels", "ini_th_fast", "min_th_fast")
    IMAGE_FIELD_NUMBER: _ClassVar[int]
    N_FEATURES_FIELD_NUMBER: _ClassVar[int]
    SCALE_FACTOR_FIELD_NUMBER: _ClassVar[int]
    N_LEVELS_FIELD_NUMBER: _ClassVar[int]
    INI_TH_FAST_FIELD_NUMBER: _ClassVar[int]
    MIN_TH_FAST_FIELD_NUMBER: _ClassVar[int]
    image: _common_pb2.Array
    n_features: int
    scale_factor: float
    n_levels: int
    ini_th_fast: int
    min_th_fast: int
    def __init__(self, image: _Optional[_Union[_common_pb2.Array, _Mapping]] = ..., n_features: _Optional[int] = ..., scale_factor: _Optional[float] = ..., n_levels: _Optional[int] = ..., ini_th_fast: _Optional[int] = ..., min_th_fast: _Optional[int] = ...) -> None: ...

class AccelJob(_message.Message):
    __slots__ = ("job_id", "normalize", "ransac_hf", "orb_extract", "device_type", "backend")
    JOB_ID_FIELD_NUMBER: _ClassVar[int]
    NORMALIZE_FIELD_NUMBER: _ClassVar[int]
    RANSAC_HF_FIELD_NUMBER: _ClassVar[int]
    ORB_EXTRACT_FIELD_NUMBER: _ClassVar[int]
    DEVICE_TYPE_FIELD_NUMBER: _ClassVar[int]
    BACKEND_FIELD_NUMBER: _ClassVar[int]
    job_id: str
    normalize: NormalizeJob
    ransac_hf: RansacJob
    orb_extract: OrbJob
    device_type: str
    backend: str
    def __init__(self, job_id: _Optional[str] = ..., normalize: _Optional[_Union[NormalizeJob, _Mapping]] = ..., ransac_hf: _Optional[_Union[RansacJob, _Mapping]] = ..., orb_extract: _Optional[_Union[OrbJob, _Mapping]] = ..., device_type: _Optional[str] = ..., backend: _Optional[str] = ...) -> None: ...

class NormalizeResult(_message.Message):
    __slots__ = ("points1n", "points2n", "T1", "T2")
    POINTS1N_FIELD_NUMBER: _ClassVar[int]
    POINTS2N_FIELD_NUMBER: _ClassVar[int]
    T1_FIELD_NUMBER: _ClassVar[int]
    T2_FIELD_NUMBER: _ClassVar[int]
    points1n: _common_pb2.Array
    points2n: _common_pb2.Array
    T1: _common_pb2.Array
    T2: _common_pb2.Array
    def __init__(self, points1n: _Optional[_Union[_common_pb2.Array, _Mapping]] = ..., points2n: _Optional[_Union[_common_pb2.Array, _Mapping]] = ..., T1: _Optional[_Union[_common_pb2.Array, _Mapping]] = ..., T2: _Optional[_Union[_common_pb2.Array, _Mapping]] = ...) -> None: ...

class RansacResult(_message.Message):
    __slots__ = ("H21", "score_h", "inliers_h", "best_iter_h", "scores_h", "counts_h", "F21", "score_f", "inliers_f", "best_iter_f", "scores_f", "counts_f", "rh", "model", "sample_sets")
    H21_FIELD_NUMBER: _ClassVar[int]
    SCORE_H_FIELD_NUMBER: _ClassVar[int]
    INLIERS_H_FIELD_NUMBER: _ClassVar[int]
    BEST_ITER_H_FIELD_NUMBER: _ClassVar[int]
    SCORES_H_FIELD_NUMBER: _ClassVar[int]
    COUNTS_H_FIELD_NUMBER: _ClassVar[int]
    F21_FIELD_NUMBER: _ClassVar[int]
    SCORE_F_FIELD_NUMBER: _ClassVar[int]
    INLIERS_F_FIELD_NUMBER: _ClassVar[int]
    BEST_ITER_F_FIELD_NUMBER: _ClassVar[int]
    SCORES_F_FIELD_NUMBER: _ClassVar[int]
    COUNTS_F_FIELD_NUMBER: _ClassVar[int]
    RH_FIELD_NUMBER: _ClassVar[int]
    MODEL_FIELD_NUMBER: _ClassVar[int]
    SAMPLE_SETS_FIELD_NUMBER: _ClassVar[int]
    H21: _common_pb2.Array
    score_h: float
    inliers_h: _common_pb2.Array
    best_iter_h: int
    scores_h: _common_pb2.Array
    counts_h: _common_pb2.Array
    F21: _common_pb2.Array
    score_f: float
    inliers_f: _common_pb2.Array
    best_iter_f: int
    scores_f: _common_pb2.Array
    counts_f: _common_pb2.Array
    rh: float
    model: str
    sample_sets: _common_pb2.Array
    def __init__(self, H21: _Optional[_Union[_common_pb2.Array, _Mapping]] = ..., score_h: _Optional[float] = ..., inliers_h: _Optional[_Union[_common_pb2.Array, _Mapping]] = ..., best_iter_h: _Optional[int] = ..., scores_h: _Optional[_Union[_common_pb2.Array, _Mapping]] = ..., counts_h: _Optional[_Union[_common_pb2.Array, _Mapping]] = ..., F21: _Optional[_Union[_common_pb2.Array, _Mapping]] = ..., score_f: _Optional[float] = ..., inliers_f: _Optional[_Union[_common_pb2.Array, _Mapping]] = ..., best_iter_f: _Optional[int] = ..., scores_f: _Optional[_Union[_common_pb2.Array, _Mapping]] = ..., counts_f: _Optional[_Union[_common_pb2.Array, _Mapping]] = ..., rh: _Optional[float] = ..., model: _Optional[str] = ..., sample_sets: _Optional[_Union[_common_pb2.Array, _Mapping]] = ...) -> None: ...

class OrbResult(_message.Message):
    __slots__ = ("uv", "octave", "angle", "response", "size", "desc")
    UV_FIELD_NUMBER: _ClassVar[int]
    OCTAVE_FIELD_NUMBER: _ClassVar[int]
    ANGLE_FIELD_NUMBER: _ClassVar[int]
    RESPONSE_FIELD_NUMBER: _ClassVar[int]
    SIZE_FIELD_NUMBER: _ClassVar[int]
    DESC_FIELD_NUMBER: _ClassVar[int]
    uv: _common_pb2.Array
    octave: _common_pb2.Array
    angle: _common_pb2.Array
    response: _common_pb2.Array
    size: _common_pb2.Array
    desc: _common_pb2.Array
    def __init__(self, uv: _Optional[_Union[_common_pb2.Array, _Mapping]] = ..., octave: _Optional[_Union[_common_pb2.Array, _Mapping]] = ..., angle: _Optional[_Union[_common_pb2.Array, _Mapping]] = ..., response: _Optional[_Union[_common_pb2.Array, _Mapping]] = ..., size: _Optional[_Union[_common_pb2.Array, _Mapping]] = ..., desc: _Optional[_Union[_common_pb2.Array, _Mapping]] = ...) -> None: ...

class AccelResult(_message.Message):
    __slots__ = ("job_id", "worker_id", "backend", "device", "compute_ms", "kernel_ms", "normalize", "ransac_hf", "orb_extract")
    JOB_ID_FIELD_NUMBER: _ClassVar[int]
    WORKER_ID_FIELD_NUMBER: _ClassVar[int]
    BACKEND_FIELD_NUMBER: _ClassVar[int]
    DEVICE_FIELD_NUMBER: _ClassVar[int]
    COMPUTE_MS_FIELD_NUMBER: _ClassVar[int]
    KERNEL_MS_FIELD_NUMBER: _ClassVar[int]
    NORMALIZE_FIELD_NUMBER: _ClassVar[int]
    RANSAC_HF_FIELD_NUMBER: _ClassVar[int]
    ORB_EXTRACT_FIELD_NUMBER: _ClassVar[int]
    job_id: str
    worker_id: str
    backend: str
    device: str
    compute_ms: float
    kernel_ms: float
    normalize: NormalizeResult
    ransac_hf: RansacResult
    orb_extract: OrbResult
    def __init__(self, job_id: _Optional[str] = ..., worker_id: _Optional[str] = ..., backend: _Optional[str] = ..., device: _Optional[str] = ..., compute_ms: _Optional[float] = ..., kernel_ms: _Optional[float] = ..., normalize: _Optional[_Union[NormalizeResult, _Mapping]] = ..., ransac_hf: _Optional[_Union[RansacResult, _Mapping]] = ..., orb_extract: _Optional[_Union[OrbResult, _Mapping]] = ...) -> None: ...

class AccelError(_message.Message):
    __slots__ = ("code", "message", "job_id", "worker_id")
    class Code(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
        __slots__ = ()
        CODE_UNSPECIFIED: _ClassVar[AccelError.Code]
        BAD_JOB: _ClassVar[AccelError.Code]
        WRONG_VERSION: _ClassVar[AccelError.Code]
        MALFORMED: _ClassVar[AccelError.Code]
        WRONG_OP: _ClassVar[AccelError.Code]
        BUSY: _ClassVar[AccelError.Code]
        INTERNAL: _ClassVar[AccelError.Code]
        SHUTTING_DOWN: _ClassVar[AccelError.Code]
    CODE_UNSPECIFIED: AccelError.Code
    BAD_JOB: AccelError.Code
    WRONG_VERSION: AccelError.Code
    MALFORMED: AccelError.Code
    WRONG_OP: AccelError.Code
    BUSY: AccelError.Code
    INTERNAL: AccelError.Code
    SHUTTING_DOWN: AccelError.Code
    CODE_FIELD_NUMBER: _ClassVar[int]
    MESSAGE_FIELD_NUMBER: _ClassVar[int]
    JOB_ID_FIELD_NUMBER: _ClassVar[int]
    WORKER_ID_FIELD_NUMBER: _ClassVar[int]
    code: AccelError.Code
    message: str
    job_id: str
    worker_id: str
    def __init__(self, code: _Optional[_Union[AccelError.Code, str]] = ..., message: _Optional[str] = ..., job_id: _Optional[str] = ..., worker_id: _Optional[str] = ...) -> None: ...

class Device(_message.Message):
    __slots__ = ("backend", "name", "type", "slug", "vendor", "compute_units", "global_mem_bytes", "local_mem_bytes", "max_work_group_size", "jobs", "kernel_variant", "platform", "driver")
    BACKEND_FIELD_NUMBER: _ClassVar[int]
    NAME_FIELD_NUMBER: _ClassVar[int]
    TYPE_FIELD_NUMBER: _ClassVar[int]
    SLUG_FIELD_NUMBER: _ClassVar[int]
    VENDOR_FIELD_NUMBER: _ClassVar[int]
    COMPUTE_UNITS_FIELD_NUMBER: _ClassVar[int]
    GLOBAL_MEM_BYTES_FIELD_NUMBER: _ClassVar[int]
    LOCAL_MEM_BYTES_FIELD_NUMBER: _ClassVar[int]
    MAX_WORK_GROUP_SIZE_FIELD_NUMBER: _ClassVar[int]
    JOBS_FIELD_NUMBER: _ClassVar[int]
    KERNEL_VARIANT_FIELD_NUMBER: _ClassVar[int]
    PLATFORM_FIELD_NUMBER: _ClassVar[int]
    DRIVER_FIELD_NUMBER: _ClassVar[int]
    backend: str
    name: str
    type: str
    slug: str
    vendor: str
    compute_units: int
    global_mem_bytes: int
    local_mem_bytes: int
    max_work_group_size: int
    jobs: _containers.RepeatedScalarFieldContainer[str]
    kernel_variant: str
    platform: str
    driver: str
    def __init__(self, backend: _Optional[str] = ..., name: _Optional[str] = ..., type: _Optional[str] = ..., slug: _Optional[str] = ..., vendor: _Optional[str] = ..., compute_units: _Optional[int] = ..., global_mem_bytes: _Optional[int] = ..., local_mem_bytes: _Optional[int] = ..., max_work_group_size: _Optional[int] = ..., jobs: _Optional[_Iterable[str]] = ..., kernel_variant: _Optional[str] = ..., platform: _Optional[str] = ..., driver: _Optional[str] = ...) -> None: ...

class WorkerStats(_message.Message):
    __slots__ = ("served", "failed", "mean_job_ms", "in_flight", "rejected_busy", "served_by_op", "failed_by_code", "served_shm")
    class ServedByOpEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: int
        def __init__(self, key: _Optional[str] = ..., value: _Optional[int] = ...) -> None: ...
    class FailedByCodeEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: int
        def __init__(self, key: _Optional[str] = ..., value: _Optional[int] = ...) -> None: ...
    SERVED_FIELD_NUMBER: _ClassVar[int]
    FAILED_FIELD_NUMBER: _ClassVar[int]
    MEAN_JOB_MS_FIELD_NUMBER: _ClassVar[int]
    IN_FLIGHT_FIELD_NUMBER: _ClassVar[int]
    REJECTED_BUSY_FIELD_NUMBER: _ClassVar[int]
    SERVED_BY_OP_FIELD_NUMBER: _ClassVar[int]
    FAILED_BY_CODE_FIELD_NUMBER: _ClassVar[int]
    SERVED_SHM_FIELD_NUMBER: _ClassVar[int]
    served: int
    failed: int
    mean_job_ms: float
    in_flight: int
    rejected_busy: int
    served_by_op: _containers.ScalarMap[str, int]
    failed_by_code: _containers.ScalarMap[str, int]
    served_shm: int
    def __init__(self, served: _Optional[int] = ..., failed: _Optional[int] = ..., mean_job_ms: _Optional[float] = ..., in_flight: _Optional[int] = ..., rejected_busy: _Optional[int] = ..., served_by_op: _Optional[_Mapping[str, int]] = ..., failed_by_code: _Optional[_Mapping[str, int]] = ..., served_shm: _Optional[int] = ...) -> None: ...

class WorkerCapabilities(_message.Message):
    __slots__ = ("worker_id", "host", "pid", "devices", "ops", "concurrency", "queue_limit", "stats", "started_at", "status", "schemas")
    class SchemasEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: str
        def __init__(self, key: _Optional[str] = ..., value: _Optional[str] = ...) -> None: ...
    WORKER_ID_FIELD_NUMBER: _ClassVar[int]
    HOST_FIELD_NUMBER: _ClassVar[int]
    PID_FIELD_NUMBER: _ClassVar[int]
    DEVICES_FIELD_NUMBER: _ClassVar[int]
    OPS_FIELD_NUMBER: _ClassVar[int]
    CONCURRENCY_FIELD_NUMBER: _ClassVar[int]
    QUEUE_LIMIT_FIELD_NUMBER: _ClassVar[int]
    STATS_FIELD_NUMBER: _ClassVar[int]
    STARTED_AT_FIELD_NUMBER: _ClassVar[int]
    STATUS_FIELD_NUMBER: _ClassVar[int]
    SCHEMAS_FIELD_NUMBER: _ClassVar[int]
    worker_id: str
    host: str
    pid: int
    devices: _containers.RepeatedCompositeFieldContainer[Device]
    ops: _containers.RepeatedScalarFieldContainer[str]
    concurrency: int
    queue_limit: int
    stats: WorkerStats
    started_at: float
    status: str
    schemas: _containers.ScalarMap[str, str]
    def __init__(self, worker_id: _Optional[str] = ..., host: _Optional[str] = ..., pid: _Optional[int] = ..., devices: _Optional[_Iterable[_Union[Device, _Mapping]]] = ..., ops: _Optional[_Iterable[str]] = ..., concurrency: _Optional[int] = ..., queue_limit: _Optional[int] = ..., stats: _Optional[_Union[WorkerStats, _Mapping]] = ..., started_at: _Optional[float] = ..., status: _Optional[str] = ..., schemas: _Optional[_Mapping[str, str]] = ...) -> None: ...
