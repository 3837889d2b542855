"""Router + accel-worker processes + worker-pool client, all real, on loopback.

Jobs are small (400 matches, 60 iterations) so each test stays short on a 2-core machine.
"""

from __future__ import annotations

import signal
import threading
import time

import numpy as np
import pytest
from needs import import_or_skip

zenoh = import_or_skip("zenoh", "zenoh", "eclipse-zenoh (the 'services' extra) is not installed")

from zenoh_procs import client_session, start_router, start_worker  # noqa: E402

from hetslam.accel import AccelJobError, NormalizeJob, RansacJob, run_job  # noqa: E402
from hetslam.accel.scenes import two_view_scene  # noqa: E402
from hetslam.transport import accel_messages as am  # noqa: E402
from hetslam.transport import codec, keys  # noqa: E402
from hetslam.services.directory import query_capabilities  # noqa: E402
from hetslam.transport.errors import WorkerPoolError  # noqa: E402
from hetslam.services.pool import WorkerPool  # noqa: E402
from hetslam.transport.proto_gen import accel_pb2  # noqa: E402


def _job(seed: int) -> RansacJob:
    x1, x2, _ = two_view_scene(400, outliers=0.2, seed=seed)
    return RansacJob(x1, x2, iterations=60, sigma=1.0, seed=seed)


def _same(a, b) -> bool:
    return a.model == b.model and a.best_iter_h == b.best_iter_h and a.best_iter_f == b.best_iter_f and \
        np.array_equal(a.inliers_h, b.inliers_h) and np.array_equal(a.inliers_f, b.inliers_f)  # fmt: skip


@pytest.fixture(scope="module")
def topology(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("pool")
    router, endpoint = start_router(tmp)
    workers = [start_worker(tmp, endpoint, wid) for wid in ("wa", "wb")]
    session = client_session(endpoint)
    pool = WorkerPool(session, timeout_s=10.0)
    try:
        assert pool.wait_for_workers(2, 30.0) == 2, [w.log() for w in workers]
        yield endpoint, session, pool, workers
    finally:
        pool.close()
        session.close()
        codes = [w.stop() for w in workers]
        router.stop()
    assert codes == [0, 0], "workers must exit 0 on SIGTERM"


def test_jobs_are_served_by_both_workers(topology):
    _, session, pool, _ = topology
    before = {wid: s["ok"] for wid, s in pool.stats()["workers"].items()}
    for seed in range(6):
        job = _job(seed)
        assert _same(pool.run_job(job), run_job(job))
    stats = pool.stats()["workers"]
    assert all(stats[w]["ok"] - before.get(w, 0) >= 2 for w in ("wa", "wb")), stats
    caps = {c.worker_id: c for c in query_capabilities(session)}
    assert set(caps) == {"wa", "wb"}
    assert all(c.stats.served >= 2 and c.stats.mean_job_ms > 0 and c.status == "serving" for c in caps.values())
    assert caps["wa"].devices[0].backend == "numpy" and caps["wa"].devices[0].slug == "cpu0"


def test_normalize_job_through_the_pool(topology):
    _, _, pool, _ = topology
    x1, x2, _ = two_view_scene(300, seed=3)
    job = NormalizeJob(x1, x2)
    got, want = pool.run_job(job), run_job(job)
    assert np.array_equal(got.points1n, want.points1n) and np.array_equal(got.T2, want.T2)


def test_bad_job_gets_an_error_reply_and_the_worker_keeps_serving(topology):
    _, session, pool, _ = topology
    job = _job(1)
    x1 = job.x1.copy()
    x1[5, 1] = np.nan
    with pytest.raises(AccelJobError, match=r"worker w[ab]: ransac job x1: NaN or Inf coordinates at rows \[5\]"):
        pool.run_job(RansacJob(x1, job.x2, iterations=60, seed=1))
    with pytest.raises(AccelJobError, match=r"shape \(4, 3\), expected \(N, 2\)"):
        pool.run_job(NormalizeJob(np.ones((4, 3)), None))
    assert _same(pool.run_job(job), run_job(job))
    failed = sum(c.stats.failed_by_code.get("BAD_JOB", 0) for c in query_capabilities(session))
    assert failed >= 2


def _raw_query(session, key: str, payload: bytes, encoding: str):
    replies = list(session.get(key, payload=payload, encoding=encoding, timeout=10.0))
    assert len(replies) == 1, f"expected one reply on {key}, got {len(replies)}"
    return replies[0]


@pytest.mark.parametrize(
    "payload_kind, encoding, code",
    [
        ("garbage", codec.encoding_of(accel_pb2.AccelJob), "MALFORMED"),
        ("job", "application/protobuf;hetslam.AccelJob/v9", "WRONG_VERSION"),
        ("job", codec.encoding_of(accel_pb2.AccelResult), "MALFORMED"),
        ("job", "text/plain", "MALFORMED"),
        ("normalize_on_ransac_key", codec.encoding_of(accel_pb2.AccelJob), "WRONG_OP"),
        ("empty", codec.encoding_of(accel_pb2.AccelJob), "MALFORMED"),
    ],
)
def test_malformed_or_wrong_version_on_the_job_key(topology, payload_kind, encoding, code):
    _, session, _, _ = topology
    good = am.job_to_proto(_job(2), "raw-1").SerializeToString()
    payload = {
        "garbage": b"\xff\xfe\x00garbage",
        "job": good,
        "normalize_on_ransac_key": am.job_to_proto(NormalizeJob(np.eye(3)[:, :2] * 5 + 1, None)).SerializeToString(),
        "empty": b"",
    }[payload_kind]
    reply = _raw_query(session, keys.job("wa", "ransac_hf"), payload, encoding)
    assert reply.ok is None
    err = codec.decode(reply.err.payload, reply.err.encoding, accel_pb2.AccelError)
    assert am.error_code_name(err) == code and err.worker_id == "wa" and err.message
    # and the worker still serves a well-formed job on the same key
    reply = _raw_query(session, keys.job("wa", "ransac_hf"), good, codec.encoding_of(accel_pb2.AccelJob))
    res = codec.decode(reply.ok.payload, reply.ok.encoding, accel_pb2.AccelResult)
    assert res.job_id == "raw-1" and res.worker_id == "wa" and res.compute_ms > 0


def test_killed_and_hung_workers_lose_no_job(tmp_path):
    router, endpoint = start_router(tmp_path)
    workers = {wid: start_worker(tmp_path, endpoint, wid) for wid in ("wk", "wl", "wm")}
    session = client_session(endpoint)
    # a generous timeout: on a loaded 2-core CI box a healthy worker must never look hung
    pool = WorkerPool(session, timeout_s=4.0, max_attempts=3)
    try:
        assert pool.wait_for_workers(3, 30.0) == 3
        jobs = [_job(s) for s in range(4)]
        want = [run_job(j) for j in jobs]
        results: list = []
        errors: list = []

        def stream(offset: int) -> None:
            try:
                for i in range(10):
                    k = (i + offset) % len(jobs)
                    results.append((k, pool.run_job(jobs[k])))
            except Exception as exc:  # reported below
                errors.append(exc)

        # wk is frozen first, so that the job the pool sends it is surely still in flight when it dies
        # (killed while it runs the job, or while the pool checks a reply that already came, would race)
        workers["wk"].signal(signal.SIGSTOP)
        threads = [threading.Thread(target=stream, args=(o,)) for o in range(2)]
        for t in threads:
            t.start()
        deadline = time.monotonic() + 20
        while pool.stats()["workers"].get("wk", {}).get("in_flight", 0) == 0 and time.monotonic() < deadline:
            time.sleep(0.001)
        workers["wk"].signal(signal.SIGKILL)  # dies with a job in flight: zero replies
        for t in threads:
            t.join(60)
        assert not errors, errors
        assert len(results) == 20 and all(_same(r, want[k]) for k, r in results)
        stats = pool.stats()
        assert stats["retries"] >= 1 and stats["workers"]["wk"]["lost"] >= 1, stats
        deadline = time.monotonic() + 5
        while "wk" in pool.workers() and time.monotonic() < deadline:
            time.sleep(0.01)
        assert "wk" not in pool.workers(), "a killed worker's liveliness token must go"

        # a hung worker keeps its liveliness token until the lease: its job times out, another serves it
        workers["wl"].signal(signal.SIGSTOP)
        for k in range(6):  # the pool may pick the healthy worker first; go on until wl was tried
            assert _same(pool.run_job(jobs[k % len(jobs)]), want[k % len(jobs)])
            if pool.stats()["workers"]["wl"]["timeouts"] >= 1:
                break
        assert pool.stats()["workers"]["wl"]["timeouts"] >= 1
        workers["wl"].signal(signal.SIGKILL)
        workers["wl"].signal(signal.SIGCONT)
    finally:
        pool.close()
        session.close()
        for w in workers.values():
            w.stop()
        router.stop()


def test_no_worker_means_local_fallback(tmp_path):
    router, endpoint = start_router(tmp_path)
    session = client_session(endpoint)
    try:
        with WorkerPool(session, timeout_s=1.0) as pool:
            job = _job(7)
            assert _same(pool.run_job(job), run_job(job))
            assert pool.stats()["local_fallbacks"] == 1
        with WorkerPool(session, timeout_s=1.0, fallback=False) as strict:
            with pytest.raises(WorkerPoolError, match="no live worker"):
                strict.run_job(job)
    finally:
        session.close()
        router.stop()


def test_sigterm_finishes_in_flight_jobs_and_exits_cleanly(tmp_path):
    router, endpoint = start_router(tmp_path)
    worker = start_worker(tmp_path, endpoint, "wt")
    session = client_session(endpoint)
    try:
        with WorkerPool(session, timeout_s=10.0, fallback=False) as pool:
            assert pool.wait_for_workers(1, 30.0) == 1
            x1, x2, _ = two_view_scene(2000, outliers=0.2, seed=9)
            job = RansacJob(x1, x2, iterations=200, seed=9)
            out = {}
            t = threading.Thread(target=lambda: out.setdefault("r", pool.run_job(job)))
            t.start()
            deadline = time.monotonic() + 20
            while time.monotonic() < deadline:  # until the worker itself reports the job running
                caps = query_capabilities(session, "wt", 2.0)
                if caps and caps[0].stats.in_flight >= 1:
                    break
            worker.signal(signal.SIGTERM)
            t.join(30)
            assert _same(out["r"], run_job(job))
            assert worker.popen.wait(15) == 0
        log = worker.log()
        assert '"event": "stopping"' in log and '"event": "stopped"' in log and '"reason": "SIGTERM"' in log
    finally:
        session.close()
        worker.stop()
        router.stop()


# -- orb_extract: a KITTI frame through router + worker, against the in-process reference -------------
def _kitti_frame(kitti07, index: int = 0) -> np.ndarray:
    import cv2

    path = sorted((kitti07 / "rgb").glob("*.png"))[index]
    return cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)


def _same_keypoints(a, b) -> bool:
    return all(getattr(a, n).dtype == getattr(b, n).dtype and np.array_equal(getattr(a, n), getattr(b, n))
               for n in am.ORB_RESULT_ARRAYS)  # fmt: skip


def test_orb_extract_of_a_kitti_frame_equals_the_reference_bitwise(topology, kitti07):
    from hetslam.accel import OrbJob

    _, session, pool, _ = topology
    before = {c.worker_id: c.stats.served_by_op.get("orb_extract", 0) for c in query_capabilities(session)}
    for index, settings in ((0, {}), (40, dict(n_features=1000, n_levels=6, ini_th_fast=25, min_th_fast=9))):
        job = OrbJob(_kitti_frame(kitti07, index), **settings)
        got, want = pool.run_job(job), run_job(job)
        assert got.backend == "numpy" and len(got) > 500
        assert _same_keypoints(got, want), f"frame {index}: remote keypoints differ from the in-process reference"
        assert all(getattr(got, n).flags.writeable for n in am.ORB_RESULT_ARRAYS)
    caps = {c.worker_id: c for c in query_capabilities(session)}
    served = {w: caps[w].stats.served_by_op.get("orb_extract", 0) - before[w] for w in caps}
    assert sum(served.values()) == 2 and all("orb_extract" in c.ops for c in caps.values())


def test_a_kitti_frame_goes_through_zenoh_shared_memory(topology, kitti07):
    """Client, router and workers share a host: the frame (450 kB) crosses in Zenoh's shared memory
    whenever the client's pool has room, which Zenoh does not promise: at least one of two frames.
    Where this process cannot lock memory without bound (no CAP_IPC_LOCK: a non-root user, root in a
    container) or /dev/shm is small (Docker's 64 MiB), hetslam turns shared memory off
    (transport/shm_allowance.py): then none may arrive so."""
    from hetslam.accel import OrbJob
    from hetslam.transport.shm_allowance import this_process_shm_blocked

    _, session, pool, _ = topology
    for wid in ("wa", "wb"):  # a session's first large message goes over TCP while Zenoh makes its SHM pool
        payload, encoding = am.pack_job(NormalizeJob(*list(two_view_scene(2000, seed=2))[:2]), "warm-up")
        assert _raw_query(session, keys.job(wid, "normalize"), bytes(payload), encoding).ok is not None
    before = {c.worker_id: c.stats.served_shm for c in query_capabilities(session)}
    for index in (0, 40):
        job = OrbJob(_kitti_frame(kitti07, index))
        assert _same_keypoints(pool.run_job(job), run_job(job))
    shm = {c.worker_id: c.stats.served_shm - before[c.worker_id] for c in query_capabilities(session)}
    blocked = this_process_shm_blocked()  # the workers and router are its children: same limits, same answer
    if blocked:
        assert sum(shm.values()) == 0, (blocked, shm)  # turned off, so no frame can have come that way
        pytest.skip(f"Zenoh shared memory is off here: {blocked}; the frames went over the link (docs/deploy.md, "
                    "'Shared memory', says how to have it)")
    assert sum(shm.values()) >= 1, shm


def test_bad_orb_job_is_named_as_in_process(topology, kitti07):
    from hetslam.accel import OrbJob

    _, _, pool, _ = topology
    img = _kitti_frame(kitti07)
    for bad, field in ((img.astype(np.float32), "dtype float32"), (img[:60, :60], "too small for 8 levels"),
                       (np.dstack([img, img]), "shape")):  # fmt: skip
        with pytest.raises(AccelJobError) as local:
            run_job(OrbJob(bad))
        with pytest.raises(AccelJobError, match=r"worker w[ab]: orb job image: .*" + field) as remote:
            pool.run_job(OrbJob(bad))
        assert str(remote.value).split(": ", 1)[1] == str(local.value)
    with pytest.raises(AccelJobError, match="orb job min_th_fast: 30 > ini_th_fast 20"):
        pool.run_job(OrbJob(img, min_th_fast=30))
    with pytest.raises(AccelJobError, match="orb job n_features: 2000.5 is not an integer"):
        pool.run_job(OrbJob(img, n_features=2000.5))  # no uint32 wire form: named before it is sent


def test_orb_extract_falls_back_to_the_local_reference(tmp_path, kitti07):
    from hetslam.accel import OrbJob

    router, endpoint = start_router(tmp_path)
    session = client_session(endpoint)
    try:
        with WorkerPool(session, timeout_s=1.0) as pool:
            job = OrbJob(_kitti_frame(kitti07, 10), n_features=800)
            assert _same_keypoints(pool.run_job(job), run_job(job))
            assert pool.stats()["local_fallbacks"] == 1
    finally:
        session.close()
        router.stop()


def test_packed_payload_views_and_plain_v1_jobs_agree(topology):
    # the same job as a v1 (plain protobuf) query and a v2 (packed) query: the worker answers each
    # in its own version, with the same numbers
    _, session, _, _ = topology
    job = _job(4)
    plain = _raw_query(session, keys.job("wb", "ransac_hf"), am.job_to_proto(job, "v1").SerializeToString(),
                       codec.encoding_of(accel_pb2.AccelJob))  # fmt: skip
    payload, encoding = am.pack_job(job, "v2")
    packed_reply = _raw_query(session, keys.job("wb", "ransac_hf"), bytes(payload), encoding)
    assert str(plain.ok.encoding).endswith("hetslam.AccelResult/v1") and str(packed_reply.ok.encoding).endswith("/v2")
    a = am.result_from_proto(codec.decode(plain.ok.payload, plain.ok.encoding, accel_pb2.AccelResult))
    msg, b = am.unpack_result(packed_reply.ok.payload, packed_reply.ok.encoding)
    assert msg.job_id == "v2" and _same(a, b) and np.array_equal(a.scores_h, b.scores_h) and a.rh == b.rh


def test_the_tracker_extractor_sends_frames_to_the_workers_with_accel_pool(topology, kitti07):
    """The tracker service's `accel: pool` path: tracking/extraction.py's JobExtractor through the pool."""
    from hetslam.features import ORBExtractor
    from hetslam.tracking.extraction import JobExtractor, choose_orb_backend

    _, session, pool, _ = topology
    settings = (2000, 1.2, 8, 20, 7)
    choice = choose_orb_backend("pool", settings, 1226, 370)
    extractor = JobExtractor(choice, settings, pool.run_job)
    before = sum(c.stats.served_by_op.get("orb_extract", 0) for c in query_capabilities(session))
    image = _kitti_frame(kitti07, 80)
    got, want = extractor.extract(image), ORBExtractor(*settings).extract(image)
    assert extractor.fallback is None
    assert all(np.array_equal(getattr(got, n), getattr(want, n)) for n in ("uv", "octave", "angle", "response", "desc"))
    assert sum(c.stats.served_by_op.get("orb_extract", 0) for c in query_capabilities(session)) == before + 1
    with pytest.raises(AccelJobError, match="needs a worker pool"):
        JobExtractor(choice, settings, None)
