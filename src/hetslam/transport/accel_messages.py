"""hetslam.accel jobs and results <-> their wire messages (AccelJob, AccelResult, AccelError).

The job arrays are carried as sent (no dtype or shape forced here): the worker's run_job validates
them with the same rules as an in-process call, so a bad job gets the same AccelJobError message
whether it ran locally or on a worker.

Two wire forms (docs/protocol.md): v2, packed (hetslam.transport.packed: the message as a header,
the arrays as raw bytes beside it, read as numpy views), which the pool sends and a worker answers
in; and v1, plain protobuf with the arrays inside, which a worker still answers (in v1) for older
pools. The *_to_proto / *_from_proto functions build both: with a `sink` / `source` the arrays are
packed, without one they are inline.
"""

from __future__ import annotations

import numpy as np

from hetslam.accel import DeviceCapabilities, NormalizeJob, NormalizeResult, OrbJob, OrbResult, RansacJob, RansacResult
from hetslam.transport import codec, packed
from hetslam.transport.arrays import array_from_proto, array_to_proto
from hetslam.transport.errors import MalformedMessageError
from hetslam.transport.proto_gen import accel_pb2

OP_OF_FIELD = {"normalize": "normalize", "ransac_hf": "ransac_hf", "orb_extract": "orb_extract"}
JOB_TYPES = "NormalizeJob, RansacJob or OrbJob"
PLAIN_VERSION = 1  # AccelJob / AccelResult with the arrays inside (codec.encode)
PACKED_VERSION = packed.PACKED_VERSION  # ... with the arrays beside (packed.encode)
JOB_ENCODING = codec.encoding_of_version(accel_pb2.AccelJob, PACKED_VERSION)


def job_op(job) -> str:
    """'normalize' | 'ransac_hf' | 'orb_extract' for a job dataclass or an AccelJob message."""
    if isinstance(job, accel_pb2.AccelJob):
        which = job.WhichOneof("job")
        if which is None:
            raise MalformedMessageError("AccelJob has no job set (normalize, ransac_hf or orb_extract)")
        return which
    op = getattr(type(job), "op", None)
    if op not in OP_OF_FIELD:
        raise MalformedMessageError(f"{type(job).__name__} is not an accel job ({JOB_TYPES})")
    return op


def _uint(what: str, v) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
        raise MalformedMessageError(f"{what} {v!r} is not a non-negative integer")
    return int(v)


def job_to_proto(job, job_id: str = "", device_type: str = "", backend: str = "", sink=None) -> accel_pb2.AccelJob:
    msg = accel_pb2.AccelJob(job_id=job_id, device_type=device_type, backend=backend)
    if isinstance(job, NormalizeJob):
        array_to_proto(job.points1, msg.normalize.points1, sink)
        if job.points2 is not None:
            array_to_proto(job.points2, msg.normalize.points2, sink)
    elif isinstance(job, OrbJob):
        o = msg.orb_extract
        settings = (job.n_features, job.n_levels, job.ini_th_fast, job.min_th_fast)
        if job.image is None or not all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) and 0 <= v < 2**32 for v in settings):
            # no wire form: the contract's own check names the field, as run_job in-process would
            from hetslam.accel.jobs import validate_orb

            validate_orb(job)
            raise MalformedMessageError(f"orb job settings {settings} have no uint32 wire form")
        array_to_proto(job.image, o.image, sink)
        o.n_features, o.n_levels, o.ini_th_fast, o.min_th_fast = (int(v) for v in settings)
        o.scale_factor = float(job.scale_factor)
    elif isinstance(job, RansacJob):
        r = msg.ransac_hf
        array_to_proto(job.x1, r.x1, sink)
        array_to_proto(job.x2, r.x2, sink)
        if job.iterations is not None:
            r.iterations = _uint("ransac job iterations", job.iterations)
        r.sigma = float(job.sigma)
        if job.sample_sets is not None:
            array_to_proto(np.asarray(job.sample_sets), r.sample_sets, sink)
        if job.seed is not None:
            r.seed = _uint("ransac job seed", job.seed)
    else:
        raise MalformedMessageError(f"{type(job).__name__} is not an accel job ({JOB_TYPES})")
    return msg


def _optional(parent, field: str, name: str, source, **expect):
    return array_from_proto(getattr(parent, field), name, source=source, **expect) if parent.HasField(field) else None


def job_from_proto(msg: accel_pb2.AccelJob, source=None) -> NormalizeJob | RansacJob | OrbJob:
    op = job_op(msg)
    if op == "normalize":
        n = msg.normalize
        if not n.HasField("points1"):
            raise MalformedMessageError("normalize job: points1 missing")
        return NormalizeJob(
            points1=array_from_proto(n.points1, "normalize job points1", source=source),
            points2=_optional(n, "points2", "normalize job points2", source),
        )
    if op == "orb_extract":
        o = msg.orb_extract
        if not o.HasField("image"):
            raise MalformedMessageError("orb job: image missing")
        return OrbJob(image=array_from_proto(o.image, "orb job image", source=source), n_features=o.n_features,
                      scale_factor=o.scale_factor, n_levels=o.n_levels, ini_th_fast=o.ini_th_fast,
                      min_th_fast=o.min_th_fast)  # fmt: skip
    r = msg.ransac_hf
    for f in ("x1", "x2"):
        if not r.HasField(f):
            raise MalformedMessageError(f"ransac job: {f} missing")
    sets = _optional(r, "sample_sets", "ransac job sample_sets", source)
    iterations = r.iterations if (r.iterations or sets is None) else None
    return RansacJob(
        x1=array_from_proto(r.x1, "ransac job x1", source=source),
        x2=array_from_proto(r.x2, "ransac job x2", source=source),
        iterations=int(iterations) if iterations is not None else None,
        sigma=r.sigma,
        sample_sets=sets,
        seed=int(r.seed) if r.HasField("seed") else None,
    )


def result_to_proto(result, job_id: str, worker_id: str, device: str, compute_ms: float, sink=None) -> accel_pb2.AccelResult:
    msg = accel_pb2.AccelResult(
        job_id=job_id, worker_id=worker_id, backend=result.backend, device=device, compute_ms=compute_ms
    )
    if result.kernel_ms is not None:
        msg.kernel_ms = float(result.kernel_ms)
    if isinstance(result, NormalizeResult):
        n = msg.normalize
        array_to_proto(result.points1n, n.points1n, sink)
        array_to_proto(result.T1, n.T1, sink)
        if result.points2n is not None:
            array_to_proto(result.points2n, n.points2n, sink)
            array_to_proto(result.T2, n.T2, sink)
    elif isinstance(result, OrbResult):
        o = msg.orb_extract
        for name in ORB_RESULT_ARRAYS:
            array_to_proto(getattr(result, name), getattr(o, name), sink)
    elif isinstance(result, RansacResult):
        r = msg.ransac_hf
        for name in ("H21", "inliers_h", "scores_h", "counts_h", "F21", "inliers_f", "scores_f", "counts_f"):
            array_to_proto(getattr(result, name), getattr(r, name), sink)
        r.score_h, r.score_f, r.rh = float(result.score_h), float(result.score_f), float(result.rh)
        r.best_iter_h, r.best_iter_f, r.model = int(result.best_iter_h), int(result.best_iter_f), result.model
        if result.sample_sets is not None:
            array_to_proto(result.sample_sets, r.sample_sets, sink)
    else:
        raise MalformedMessageError(f"{type(result).__name__} is not an accel result")
    return msg


ORB_RESULT_ARRAYS = ("uv", "octave", "angle", "response", "size", "desc")


def result_from_proto(msg: accel_pb2.AccelResult, source=None) -> NormalizeResult | RansacResult | OrbResult:
    """Checks every array's dtype and shape against the contract (a MalformedMessageError names the
    field): the job was validated by the worker, its result is checked here once."""
    which = msg.WhichOneof("result")
    kernel_ms = msg.kernel_ms if msg.HasField("kernel_ms") else None
    f8 = np.float64
    if which == "normalize":
        n = msg.normalize
        return NormalizeResult(
            points1n=array_from_proto(n.points1n, "normalize result points1n", dtype=f8, shape=(None, 2), source=source),
            points2n=_optional(n, "points2n", "normalize result points2n", source, dtype=f8, shape=(None, 2)),
            T1=array_from_proto(n.T1, "normalize result T1", dtype=f8, shape=(3, 3), source=source),
            T2=_optional(n, "T2", "normalize result T2", source, dtype=f8, shape=(3, 3)),
            backend=msg.backend,
            kernel_ms=kernel_ms,
        )
    if which == "orb_extract":
        o = msg.orb_extract
        expect = {"uv": (f8, (None, 2)), "octave": (np.int32, (None,)), "angle": (f8, (None,)),
                  "response": (f8, (None,)), "size": (f8, (None,)), "desc": (np.uint8, (None, 32))}  # fmt: skip
        arrays = {}
        for name, (dt, shape) in expect.items():
            if not o.HasField(name):
                raise MalformedMessageError(f"orb result {name}: missing")
            arrays[name] = array_from_proto(getattr(o, name), f"orb result {name}", dtype=dt, shape=shape, source=source)
        n = {len(a) for a in arrays.values()}
        if len(n) != 1:
            raise MalformedMessageError(f"orb result: arrays of different lengths {[(k, len(a)) for k, a in arrays.items()]}")
        return OrbResult(**arrays, backend=msg.backend, kernel_ms=kernel_ms)
    if which == "ransac_hf":
        r = msg.ransac_hf
        f8 = dict(dtype=np.float64)

        def arr(name, **expect):
            return array_from_proto(getattr(r, name), f"ransac result {name}", source=source, **expect)

        return RansacResult(
            H21=arr("H21", shape=(3, 3), **f8), score_h=r.score_h, inliers_h=arr("inliers_h", dtype=bool, shape=(None,)),
            best_iter_h=r.best_iter_h, scores_h=arr("scores_h", shape=(None,), **f8),
            counts_h=arr("counts_h", dtype=np.int32, shape=(None,)),
            F21=arr("F21", shape=(3, 3), **f8), score_f=r.score_f, inliers_f=arr("inliers_f", dtype=bool, shape=(None,)),
            best_iter_f=r.best_iter_f, scores_f=arr("scores_f", shape=(None,), **f8),
            counts_f=arr("counts_f", dtype=np.int32, shape=(None,)),
            rh=r.rh, model=r.model, backend=msg.backend, kernel_ms=kernel_ms,
            sample_sets=_optional(r, "sample_sets", "ransac result sample_sets", source, dtype=np.int32, shape=(None, 8)),
        )  # fmt: skip
    raise MalformedMessageError("AccelResult has no result set")


# -- whole payloads --------------------------------------------------------------------------------
def pack_job(job, job_id: str = "", device_type: str = "", backend: str = "") -> tuple[bytearray, str]:
    """A job as the pool sends it: a packed AccelJob (v2) -> (payload, encoding)."""
    sink = packed.ArraySink()
    return packed.encode(job_to_proto(job, job_id, device_type, backend, sink), sink)


def unpack_job(payload, encoding) -> tuple[accel_pb2.AccelJob, NormalizeJob | RansacJob | OrbJob, int]:
    """A received job, packed (v2) or plain (v1) -> (message, job, version). The job's arrays are
    read-only views of the payload (v2): the accel contract never writes to a job's arrays."""
    version = codec.check_encoding(encoding, accel_pb2.AccelJob, PACKED_VERSION, PLAIN_VERSION)
    if version == PACKED_VERSION:
        msg, source = packed.decode(payload, encoding, accel_pb2.AccelJob)
    else:
        msg, source = codec.decode(payload, encoding, accel_pb2.AccelJob), None
    return msg, job_from_proto(msg, source), version


def pack_result(result, job_id: str, worker_id: str, device: str, compute_ms: float, version: int = PACKED_VERSION):
    """A worker's answer in the job's version -> (payload, encoding)."""
    if version == PLAIN_VERSION:
        return codec.encode(result_to_proto(result, job_id, worker_id, device, compute_ms))
    sink = packed.ArraySink()
    return packed.encode(result_to_proto(result, job_id, worker_id, device, compute_ms, sink), sink)


def unpack_result(payload, encoding) -> tuple[accel_pb2.AccelResult, NormalizeResult | RansacResult | OrbResult]:
    """A packed AccelResult -> (message, result); the result's arrays are writable views of one
    copy of the payload."""
    msg, source = packed.decode(payload, encoding, accel_pb2.AccelResult, writable=True)
    return msg, result_from_proto(msg, source)


def error_to_proto(code: str, message: str, job_id: str = "", worker_id: str = "") -> accel_pb2.AccelError:
    return accel_pb2.AccelError(code=accel_pb2.AccelError.Code.Value(code), message=message, job_id=job_id, worker_id=worker_id)


def error_code_name(err: accel_pb2.AccelError) -> str:
    return accel_pb2.AccelError.Code.Name(err.code)


def device_to_proto(dev: DeviceCapabilities, slug: str) -> accel_pb2.Device:
    return accel_pb2.Device(
        backend=dev.backend, name=dev.name, type=dev.type, slug=slug, vendor=dev.vendor,
        compute_units=int(dev.compute_units), global_mem_bytes=int(dev.global_mem_bytes),
        local_mem_bytes=int(dev.local_mem_bytes), max_work_group_size=int(dev.max_work_group_size),
        jobs=list(dev.jobs), kernel_variant=dev.kernel_variant, platform=dev.platform, driver=dev.driver,
    )  # fmt: skip
