"""Roles on the bus (issue 15): a secure topology (`hetslam up --secure`: mutual TLS with one
certificate per role, the router's access control deny by default) runs a KITTI run end to end,
and what a hostile client tried against the plain topology is refused by the router and counted
there: a forged ResetMap, Pose and status on a run's keys, a frame for the run from a process that
is not the feeder, a fake accelerator worker, a subscriber on hetslam/**. A client without a
certificate of the topology's CA cannot join at all."""

from __future__ import annotations

import json
import stat
import time
import urllib.request

import numpy as np
import pytest
from needs import import_or_skip
from waiting import wait_until

zenoh = import_or_skip("zenoh", "zenoh", "eclipse-zenoh (the 'services' extra) is not installed")
import_or_skip("cryptography", "cryptography", "cryptography (the 'services' extra) is not installed")

from hetslam.services.directory import query_capabilities  # noqa: E402
from hetslam.services.feed import feed  # noqa: E402
from hetslam.services.health import query_health  # noqa: E402
from hetslam.services.topology import Topology  # noqa: E402
from hetslam.store import PoseRecord, RunStatus  # noqa: E402
from hetslam.transport import codec, keys  # noqa: E402
from hetslam.transport import slam_messages as sm  # noqa: E402
from hetslam.transport.certificates import ROLES, common_name, ensure_secrets, read_token  # noqa: E402
from hetslam.transport.proto_gen import slam_pb2  # noqa: E402
from hetslam.transport.session import open_session, zenoh_config  # noqa: E402

RUN = "secure-kitti"
FRAMES = 25


def _wait(cond, what: str, timeout_s: float = 30.0):
    return wait_until(cond, what, timeout_s, poll_s=0.1)


@pytest.fixture(scope="module")
def secure(tmp_path_factory, kitti07):
    tmp = tmp_path_factory.mktemp("secure")
    topo = Topology(tmp, workers=1, router_port=0, api_port=0, secure=True, mapper_args=("--no-loop-closing",))
    topo.start()
    feeder = open_session("client", [topo.endpoint], role="feeder", secrets=topo.secrets)
    watcher = topo.session()  # the api role: health queries
    try:
        summary = feed(feeder, str(kitti07), RUN, rate="max", max_frames=FRAMES)
        # the run is settled once the tracker has nothing pending and the mapper's queue is empty
        def settled():
            t = [h for h in query_health(watcher, "tracker") if RUN in h.get("runs", {})]
            m = [h for h in query_health(watcher, "mapper") if RUN in h.get("runs", {})]
            return (t and m and not t[0]["runs"][RUN]["keyframes_pending"] and not m[0]["runs"][RUN]["queued"]
                    and (t[0], m[0]))  # fmt: skip

        _wait(settled, "the run to settle in tracker and mapper", 120)
        yield {"topo": topo, "feeder": feeder, "watcher": watcher, "summary": summary, "tmp": tmp}
    finally:
        feeder.close()
        watcher.close()
        codes = topo.stop()
        assert set(codes.values()) == {0}, codes


def _as(topo, role: str, secrets=None):
    return zenoh.open(zenoh_config("client", [topo.endpoint], connect_timeout_s=5.0, role=role, secrets=secrets or topo.secrets))


def _router(session) -> dict:
    (h,) = query_health(session, "router")
    return h


def _refused(session, role: str, message: str, flow: str = "ingress") -> int:
    return sum(r["count"] for r in _router(session)["refused"] if (r["role"], r["message"], r["flow"]) == (role, message, flow))


def _rest(topo, path: str):
    token = read_token(topo.secrets)
    req = urllib.request.Request(topo.api_url + path, headers={"Authorization": f"Bearer {token}"})
    with urllib.request.urlopen(req, timeout=10) as r:
        return json.loads(r.read())


def _mapper_run(session) -> dict:
    (m,) = [h for h in query_health(session, "mapper")]
    return m["runs"][RUN]


def test_the_secrets_are_made_once_with_the_role_in_each_certificate(secure):
    secrets = secure["topo"].secrets
    for role in ROLES:
        assert common_name(secrets / f"{role}.pem") == role
        assert stat.S_IMODE((secrets / f"{role}-key.pem").stat().st_mode) == 0o600
    assert stat.S_IMODE((secrets / "api-token").stat().st_mode) == 0o600
    assert len(read_token(secrets)) >= 32
    assert ensure_secrets(secrets) == []  # a second start reuses every file
    assert secure["topo"].endpoint.startswith("tls/")


def test_a_kitti_run_goes_end_to_end_through_the_secure_topology(secure):
    outcomes = secure["summary"].outcomes
    assert len(outcomes) == FRAMES
    assert sum(state == "OK" for state in outcomes.values()) >= FRAMES - 8  # the first frames initialize
    traj = _rest(secure["topo"], f"/runs/{RUN}/trajectory?format=json")
    assert traj["count"] >= FRAMES - 8
    m = _mapper_run(secure["watcher"])
    assert m["keyframes"] >= 3 and m["map_points"] > 100
    # a normal run asks nothing the roles may not do
    assert _router(secure["watcher"])["refused_ingress"] == 0


def test_forged_reset_map_pose_status_and_frame_are_refused_and_counted(secure):
    topo, watcher = secure["topo"], secure["watcher"]
    before_map = _mapper_run(watcher)
    before_traj = _rest(topo, f"/runs/{RUN}/trajectory?format=json&all_frames=true")
    before_status = _rest(topo, f"/runs/{RUN}/status")
    (tracker_before,) = query_health(watcher, "tracker")
    counted = {(role, "Put"): _refused(watcher, role, "Put") for role in ("feeder", "worker", "api", "mapper")}

    forged_status = sm.status_to_proto(RunStatus(run=RUN, state="LOST", reason="forged", frames_seen=999999, frames_lost=0,
                                                 keyframes=0, map_points=0, last_frame_index=999999, timestamp=0.0))
    forged_pose = sm.pose_to_proto(RUN, PoseRecord(10, 1.0, None, "LOST", "forged"))
    ghost_pose = sm.pose_to_proto("ghost-run", PoseRecord(0, 0.0, np.eye(4), "OK"))
    wrong_frame = sm.frame_to_proto(RUN, 10, 1.0, np.zeros((40, 30), np.uint8))
    sent = {}
    # each message from roles that may not send it: the feeder (keyframes, poses, status), a
    # worker, the API, and the mapper putting a frame (only the feeder may)
    attempts = [("feeder", keys.keyframes(RUN), slam_pb2.ResetMap(run=RUN)), ("feeder", keys.poses(RUN), forged_pose),
                ("feeder", keys.status(RUN), forged_status), ("worker", keys.keyframes(RUN), slam_pb2.ResetMap(run=RUN)),
                ("worker", keys.poses("ghost-run"), ghost_pose), ("api", keys.status(RUN), forged_status),
                ("mapper", keys.frames(RUN), wrong_frame), ("api", keys.frames(RUN), wrong_frame)]  # fmt: skip
    sessions = {}
    try:
        for role, key, msg in attempts:
            s = sessions.get(role) or sessions.setdefault(role, _as(topo, role))
            payload, encoding = codec.encode(msg)
            s.put(key, payload, encoding=encoding)
            sent[role] = sent.get(role, 0) + 1
        _wait(lambda: all(_refused(watcher, r, "Put") - counted[(r, "Put")] >= n for r, n in sent.items()),
              "the router to count every forged put", 15)
        time.sleep(1.0)  # what got through (nothing should) would have reached the services by now
    finally:
        for s in sessions.values():
            s.close()
    # counted once per message, by role
    for role, n in sent.items():
        assert _refused(watcher, role, "Put") - counted[(role, "Put")] == n, (role, _router(watcher)["refused"])
    # nothing changed: the mapper's map, the stored trajectory and status, the tracker's run
    after_map = _mapper_run(watcher)
    assert (after_map["keyframes"], after_map["map_points"], after_map["map_seq"]) == (
        before_map["keyframes"], before_map["map_points"], before_map["map_seq"])  # fmt: skip
    assert _rest(topo, f"/runs/{RUN}/trajectory?format=json&all_frames=true") == before_traj
    status = _rest(topo, f"/runs/{RUN}/status")
    assert status == before_status and status["reason"] != "forged" and status["frames_seen"] == FRAMES
    assert "ghost-run" not in {r["run"] for r in _rest(topo, "/runs")}
    (tracker_after,) = query_health(watcher, "tracker")
    assert tracker_after["runs"][RUN]["frames_seen"] == tracker_before["runs"][RUN]["frames_seen"] == FRAMES
    assert tracker_after["rejected"] == tracker_before["rejected"]  # refused at the router, never delivered


def test_only_workers_declare_worker_tokens_and_job_queryables(secure):
    topo, watcher = secure["topo"], secure["watcher"]
    before_tok = _refused(watcher, "api", "Liveliness Token")
    before_q = _refused(watcher, "api", "Declare Queryable")
    fake = _as(topo, "api")
    try:
        q = fake.declare_queryable(keys.job("fake", "ransac_hf"), lambda query: query.reply(query.key_expr, b"identity"))
        cq = fake.declare_queryable(keys.caps("fake"), lambda query: query.reply(query.key_expr, b"{}"))
        tok = fake.liveliness().declare_token(keys.worker_token("numpy", "fake", "cpu0"))
        _wait(lambda: _refused(watcher, "api", "Declare Queryable") >= before_q + 2
              and _refused(watcher, "api", "Liveliness Token") > before_tok, "the refused queryables and token", 15)
        time.sleep(0.5)
        # the workers the tracker's pool would route to: the real one alone
        listed = sorted(c.worker_id for c in query_capabilities(watcher, "*", 2.0))
        tokens = sorted(str(r.ok.key_expr) for r in watcher.liveliness().get(keys.WORKER_TOKENS, timeout=2.0) if r.ok)
        tok.undeclare()
        cq.undeclare()
        q.undeclare()
    finally:
        fake.close()
    assert listed == ["w0"]
    assert all("/fake/" not in t for t in tokens) and tokens
    assert _rest(topo, "/workers") and {w["worker_id"] for w in _rest(topo, "/workers")} == {"w0"}
    assert _refused(watcher, "api", "Liveliness Token") == before_tok + 1
    assert _refused(watcher, "api", "Declare Queryable") == before_q + 2


def test_a_subscriber_on_everything_gets_nothing_without_the_right(secure, kitti07):
    """A worker's certificate (a real role) subscribing to hetslam/** sees no frame, pose or map
    update of a run that goes on meanwhile; the API role, which may read the runs, sees them."""
    topo, watcher = secure["topo"], secure["watcher"]
    spy, reader = _as(topo, "worker"), _as(topo, "api")
    spied, read = [], []
    try:
        spy.declare_subscriber("hetslam/**", lambda s: spied.append(str(s.key_expr)))
        reader.declare_subscriber("hetslam/run/**", lambda s: read.append(str(s.key_expr)))
        _wait(lambda: _refused(watcher, "worker", "Declare Subscriber") >= 1, "the refused subscription", 15)
        time.sleep(0.3)
        feed(secure["feeder"], str(kitti07), "secure-spied", rate="max", max_frames=4)
        _wait(lambda: any(k.endswith("/poses") for k in read), "the API role to see the poses", 15)
    finally:
        spy.close()
        reader.close()
    assert spied == []
    assert any(k.endswith("secure-spied/frames") for k in read)


def test_a_client_without_a_certificate_of_the_ca_cannot_join(secure, tmp_path, monkeypatch):
    topo = secure["topo"]
    monkeypatch.delenv("HETSLAM_SECRETS", raising=False)
    port = topo.router_port
    # plain TCP to the TLS port: no Zenoh session
    with pytest.raises(zenoh.ZError):
        zenoh.open(zenoh_config("client", [f"tcp/127.0.0.1:{port}"], connect_timeout_s=2.0))
    # TLS that trusts the CA but shows no certificate: mutual TLS refuses it
    cfg = zenoh_config("client", [f"tls/127.0.0.1:{port}"], connect_timeout_s=2.0)
    cfg.insert_json5("transport/link/tls", json.dumps({"root_ca_certificate": str(topo.secrets / "ca.pem")}))
    with pytest.raises(zenoh.ZError):
        zenoh.open(cfg)
    # a feeder certificate of another CA
    other = tmp_path / "other"
    ensure_secrets(other)
    with pytest.raises(zenoh.ZError):
        _as(topo, "feeder", secrets=other)


def test_secure_sessions_refuse_plain_endpoints_and_peers(secure):
    from hetslam.transport.errors import ServiceConfigError

    secrets = secure["topo"].secrets
    with pytest.raises(ServiceConfigError, match="TLS"):
        zenoh_config("client", ["tcp/127.0.0.1:7447"], role="feeder", secrets=secrets)
    with pytest.raises(ServiceConfigError, match="peer"):
        zenoh_config("peer", ["tls/127.0.0.1:7447"], role="feeder", secrets=secrets)
    with pytest.raises(ServiceConfigError, match="no role"):
        zenoh_config("client", ["tls/127.0.0.1:7447"], secrets=secrets)


def test_hetslam_up_secure_writes_its_secrets_once_and_listens_on_tls(tmp_path):
    """The interface checks outside the test suite use: `hetslam up --secure --workdir DIR`."""
    import os
    import signal
    import subprocess
    import sys

    from hetslam.services.topology import free_port

    router_port, api_port = free_port(), free_port()
    cmd = [sys.executable, "-m", "hetslam.cli", "up", "--secure", "--workers", "0", "--workdir", str(tmp_path),
           "--router-port", str(router_port), "--api-port", str(api_port), "--no-loop-closing"]  # fmt: skip
    env = {k: v for k, v in os.environ.items() if k != "HETSLAM_SECRETS"}
    fingerprints = []
    for start in range(2):
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
        lines = []
        try:
            for line in proc.stdout:
                lines.append(line)
                if line.startswith("Ctrl-C"):
                    break
            out = "".join(lines)
            assert f"router   tls/127.0.0.1:{router_port}" in out, out
            assert f"secrets  {tmp_path / 'secrets'}" in out, out
        finally:
            time.sleep(1.0)  # `up` installs its SIGTERM handler just after printing that line
            proc.send_signal(signal.SIGTERM)
            rest, _ = proc.communicate(timeout=60)
        assert proc.returncode == 0 and "router 0" in rest, rest
        files = sorted(p.name for p in (tmp_path / "secrets").iterdir())
        assert files == sorted(["ca.pem", "ca-key.pem", "api-token"] + [f"{r}{s}.pem" for r in ROLES for s in ("", "-key")])
        fingerprints.append({n: (tmp_path / "secrets" / n).read_bytes() for n in files})
    assert fingerprints[0] == fingerprints[1]  # the second start reused every file
