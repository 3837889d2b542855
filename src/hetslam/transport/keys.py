"""The Zenoh key space (docs/protocol.md, ../shared/DESIGN.md).

    hetslam/run/<run>/frames | keyframes | map | poses | status
    hetslam/accel/workers/<backend>/<worker-id>/<device>   liveliness token, one per device
    hetslam/accel/caps/<worker-id>                         capabilities queryable
    hetslam/accel/jobs/<worker-id>/<op>                    job queryable, op = normalize | ransac_hf

Each worker has its own job key: Zenoh delivers a query on a key that several queryables match to
all of them, so routing a job to exactly one worker means addressing that worker.
The device segment after <worker-id> makes one token per device possible (two OpenCL devices of
one worker would otherwise share one key).
"""

from __future__ import annotations

import re

from hetslam.transport.errors import BadKeyError

ROOT = "hetslam"
RUN_STREAMS = ("frames", "keyframes", "map", "poses", "status", "snapshot")  # snapshot: the mapper's queryable
OPS = ("normalize", "ransac_hf", "orb_extract")

# A chunk is a non-empty key segment without Zenoh's wildcard/verbatim characters or separators.
_SEGMENT_RE = re.compile(r"^[A-Za-z0-9_.\-:+=@]+$")


def check_segment(what: str, value: str) -> str:
    """A run name, worker id, backend or device slug must be one plain key segment."""
    if not isinstance(value, str) or not _SEGMENT_RE.match(value):
        raise BadKeyError(
            f"{what} {value!r} is not a valid key segment (letters, digits and _ . - : + = @ only; no '/', '*', '$', '?', '#')"
        )
    return value


def run_key(run: str, stream: str) -> str:
    if stream not in RUN_STREAMS:
        raise BadKeyError(f"stream {stream!r} is not one of {', '.join(RUN_STREAMS)}")
    return f"{ROOT}/run/{check_segment('run', run)}/{stream}"


def frames(run: str) -> str:
    return run_key(run, "frames")


def keyframes(run: str) -> str:
    return run_key(run, "keyframes")


def map_updates(run: str) -> str:
    return run_key(run, "map")


def map_snapshot(run: str) -> str:
    """hetslam/run/<run>/snapshot: query (empty) -> the mapper's whole map of the run as one MapUpdate
    (a restarted tracker resumes the run from it)."""
    return run_key(run, "snapshot")


def poses(run: str) -> str:
    return run_key(run, "poses")


def status(run: str) -> str:
    return run_key(run, "status")


def all_runs(stream: str) -> str:
    """Key expression matching one stream of every run, e.g. hetslam/run/*/poses."""
    if stream not in RUN_STREAMS:
        raise BadKeyError(f"stream {stream!r} is not one of {', '.join(RUN_STREAMS)}")
    return f"{ROOT}/run/*/{stream}"


def parse_run_key(key: str) -> tuple[str, str]:
    """hetslam/run/<run>/<stream> -> (run, stream)."""
    parts = str(key).split("/")
    if len(parts) != 4 or parts[0] != ROOT or parts[1] != "run" or parts[3] not in RUN_STREAMS:
        raise BadKeyError(f"{key!r} is not a run key hetslam/run/<run>/<{'|'.join(RUN_STREAMS)}>")
    return check_segment("run", parts[2]), parts[3]


WORKER_TOKENS = f"{ROOT}/accel/workers/**"
ALL_CAPS = f"{ROOT}/accel/caps/*"


def worker_token(backend: str, worker_id: str, device: str) -> str:
    return (
        f"{ROOT}/accel/workers/{check_segment('backend', backend)}/"
        f"{check_segment('worker id', worker_id)}/{check_segment('device', device)}"
    )


def parse_worker_token(key: str) -> tuple[str, str, str]:
    """hetslam/accel/workers/<backend>/<worker-id>/<device> -> (backend, worker_id, device)."""
    parts = str(key).split("/")
    if len(parts) != 6 or parts[:3] != [ROOT, "accel", "workers"]:
        raise BadKeyError(f"{key!r} is not a worker token hetslam/accel/workers/<backend>/<worker-id>/<device>")
    return check_segment("backend", parts[3]), check_segment("worker id", parts[4]), check_segment("device", parts[5])


def caps(worker_id: str) -> str:
    return f"{ROOT}/accel/caps/{check_segment('worker id', worker_id)}"


def job(worker_id: str, op: str) -> str:
    if op not in OPS:
        raise BadKeyError(f"op {op!r} is not one of {', '.join(OPS)}")
    return f"{ROOT}/accel/jobs/{check_segment('worker id', worker_id)}/{op}"


def parse_job_key(key: str) -> tuple[str, str]:
    """hetslam/accel/jobs/<worker-id>/<op> -> (worker_id, op)."""
    parts = str(key).split("/")
    if len(parts) != 5 or parts[:3] != [ROOT, "accel", "jobs"] or parts[4] not in OPS:
        raise BadKeyError(f"{key!r} is not a job key hetslam/accel/jobs/<worker-id>/<{'|'.join(OPS)}>")
    return check_segment("worker id", parts[3]), parts[4]


SERVICES = ("tracker", "mapper", "supervisor", "router")  # supervisor: `hetslam up`'s own process (restarts per child); the router answers only in a secure topology (its refusals)


def health(service: str, service_id: str) -> str:
    """hetslam/health/<service>/<id>: query (empty) -> JSON health and counters of one service process."""
    if service not in SERVICES:
        raise BadKeyError(f"service {service!r} is not one of {', '.join(SERVICES)}")
    return f"{ROOT}/health/{service}/{check_segment('service id', service_id)}"


def all_health(service: str = "*") -> str:
    return f"{ROOT}/health/{service}/*"
