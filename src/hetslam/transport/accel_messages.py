"""hetslam.accel jobs and results <-> their wire messages (AccelJob, AccelResult, AccelError).

The job arrays are carried as sent (no dtype or shape forced here): the worker's run_job validates
them with the same rules as an in-process call, so a bad job gets the same AccelJobError message
whether it ran locally or on a worker.
"""

from __future__ import annotations

import numpy as np

from hetslam.accel import DeviceCapabilities, NormalizeJob, NormalizeResult, RansacJob, RansacResult
from hetslam.transport.arrays import array_from_proto, array_to_proto, optional_array
from hetslam.transport.errors import MalformedMessageError
from hetslam.transport.proto_gen import accel_pb2

OP_OF_FIELD = {"normalize": "normalize", "ransac_hf": "ransac_hf"}


def job_op(job) -> str:
    """'normalize' | 'ransac_hf' for a job dataclass or an AccelJob message."""
    if isinstance(job, accel_pb2.AccelJob):
        which = job.WhichOneof("job")
        if which is None:
            raise MalformedMessageError("AccelJob has neither normalize nor ransac_hf set")
        return which
    op = getattr(type(job), "op", None)
    if op not in OP_OF_FIELD:
        raise MalformedMessageError(f"{type(job).__name__} is not an accel job (NormalizeJob or RansacJob)")
    return op


def job_to_proto(job, job_id: str = "", device_type: str = "", backend: str = "") -> accel_pb2.AccelJob:
    msg = accel_pb2.AccelJob(job_id=job_id, device_type=device_type, backend=backend)
    if isinstance(job, NormalizeJob):
        array_to_proto(job.points1, msg.normalize.points1)
        if job.points2 is not None:
            array_to_proto(job.points2, msg.normalize.points2)
    elif isinstance(job, RansacJob):
        r = msg.ransac_hf
        array_to_proto(job.x1, r.x1)
        array_to_proto(job.x2, r.x2)
        if job.iterations is not None:
            if isinstance(job.iterations, bool) or not isinstance(job.iterations, (int, np.integer)) or job.iterations < 0:
                raise MalformedMessageError(f"ransac job iterations {job.iterations!r} is not a non-negative integer")
            r.iterations = int(job.iterations)
        r.sigma = float(job.sigma)
        if job.sample_sets is not None:
            array_to_proto(np.asarray(job.sample_sets), r.sample_sets)
        if job.seed is not None:
            if isinstance(job.seed, bool) or not isinstance(job.seed, (int, np.integer)) or job.seed < 0:
                raise MalformedMessageError(f"ransac job seed {job.seed!r} is not a non-negative integer")
            r.seed = int(job.seed)
    else:
        raise MalformedMessageError(f"{type(job).__name__} is not an accel job (NormalizeJob or RansacJob)")
    return msg


def job_from_proto(msg: accel_pb2.AccelJob) -> NormalizeJob | RansacJob:
    op = job_op(msg)
    if op == "normalize":
        n = msg.normalize
        if not n.HasField("points1"):
            raise MalformedMessageError("normalize job: points1 missing")
        return NormalizeJob(
            points1=array_from_proto(n.points1, "normalize job points1"),
            points2=optional_array(n, "points2", "normalize job points2"),
        )
    r = msg.ransac_hf
    for f in ("x1", "x2"):
        if not r.HasField(f):
            raise MalformedMessageError(f"ransac job: {f} missing")
    sets = optional_array(r, "sample_sets", "ransac job sample_sets")
    iterations = r.iterations if (r.iterations or sets is None) else None
    return RansacJob(
        x1=array_from_proto(r.x1, "ransac job x1"),
        x2=array_from_proto(r.x2, "ransac job x2"),
        iterations=int(iterations) if iterations is not None else None,
        sigma=r.sigma,
        sample_sets=sets,
        seed=int(r.seed) if r.HasField("seed") else None,
    )


def result_to_proto(result, job_id: str, worker_id: str, device: str, compute_ms: float) -> accel_pb2.AccelResult:
    msg = accel_pb2.AccelResult(
        job_id=job_id, worker_id=worker_id, backend=result.backend, device=device, compute_ms=compute_ms
    )
    if result.kernel_ms is not None:
        msg.kernel_ms = float(result.kernel_ms)
    if isinstance(result, NormalizeResult):
        n = msg.normalize
        array_to_proto(result.points1n, n.points1n)
        array_to_proto(result.T1, n.T1)
        if result.points2n is not None:
            array_to_proto(result.points2n, n.points2n)
            array_to_proto(result.T2, n.T2)
    elif isinstance(result, RansacResult):
        r = msg.ransac_hf
        for name in ("H21", "inliers_h", "scores_h", "counts_h", "F21", "inliers_f", "scores_f", "counts_f"):
            array_to_proto(getattr(result, name), getattr(r, name))
        r.score_h, r.score_f, r.rh = float(result.score_h), float(result.score_f), float(result.rh)
        r.best_iter_h, r.best_iter_f, r.model = int(result.best_iter_h), int(result.best_iter_f), result.model
        if result.sample_sets is not None:
            array_to_proto(result.sample_sets, r.sample_sets)
    else:
        raise MalformedMessageError(f"{type(result).__name__} is not an accel result")
    return msg


def result_from_proto(msg: accel_pb2.AccelResult) -> NormalizeResult | RansacResult:
    which = msg.WhichOneof("result")
    kernel_ms = msg.kernel_ms if msg.HasField("kernel_ms") else None
    if which == "normalize":
        n = msg.normalize
        return NormalizeResult(
            points1n=array_from_proto(n.points1n, "normalize result points1n", dtype=np.float64, shape=(None, 2)),
            points2n=optional_array(n, "points2n", "normalize result points2n", dtype=np.float64, shape=(None, 2)),
            T1=array_from_proto(n.T1, "normalize result T1", dtype=np.float64, shape=(3, 3)),
            T2=optional_array(n, "T2", "normalize result T2", dtype=np.float64, shape=(3, 3)),
            backend=msg.backend,
            kernel_ms=kernel_ms,
        )
    if which == "ransac_hf":
        r = msg.ransac_hf
        f8 = dict(dtype=np.float64)

        def arr(name, **expect):
            return array_from_proto(getattr(r, name), f"ransac result {name}", **expect)

        return RansacResult(
            H21=arr("H21", shape=(3, 3), **f8), score_h=r.score_h, inliers_h=arr("inliers_h", dtype=bool, shape=(None,)),
            best_iter_h=r.best_iter_h, scores_h=arr("scores_h", shape=(None,), **f8),
            counts_h=arr("counts_h", dtype=np.int32, shape=(None,)),
            F21=arr("F21", shape=(3, 3), **f8), score_f=r.score_f, inliers_f=arr("inliers_f", dtype=bool, shape=(None,)),
            best_iter_f=r.best_iter_f, scores_f=arr("scores_f", shape=(None,), **f8),
            counts_f=arr("counts_f", dtype=np.int32, shape=(None,)),
            rh=r.rh, model=r.model, backend=msg.backend, kernel_ms=kernel_ms,
            sample_sets=optional_array(r, "sample_sets", "ransac result sample_sets", dtype=np.int32, shape=(None, 8)),
        )  # fmt: skip
    raise MalformedMessageError("AccelResult has no result set")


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
