"""The per-role rules of a secure topology (transport/roles.py), its certificates
(transport/certificates.py) and the router's count of refusals read from Zenoh's log
(services/denials.py), on lines as Zenoh 1.10 writes them."""

from __future__ import annotations

import stat

import pytest
from needs import import_or_skip

import_or_skip("zenoh", "zenoh", "eclipse-zenoh (the 'services' extra) is not installed")
import_or_skip("cryptography", "cryptography", "cryptography (the 'services' extra) is not installed")

from hetslam.services.denials import DenialCounter, parse_decision  # noqa: E402
from hetslam.transport import keys  # noqa: E402
from hetslam.transport.certificates import ROLES, common_name, ensure_secrets, role_paths  # noqa: E402
from hetslam.transport.errors import ServiceConfigError  # noqa: E402
from hetslam.transport.roles import ROLE_RIGHTS, access_control, may  # noqa: E402

RUN = "r1"


@pytest.mark.parametrize("role, stream, allowed", [
    ("feeder", "frames", True), ("feeder", "keyframes", False), ("feeder", "poses", False), ("feeder", "status", False),
    ("tracker", "keyframes", True), ("tracker", "poses", True), ("tracker", "status", True), ("tracker", "frames", False),
    ("tracker", "map", False), ("mapper", "map", True), ("mapper", "keyframes", False), ("mapper", "poses", False),
    ("worker", "frames", False), ("api", "frames", False), ("api", "status", False), ("viewer", "keyframes", False),
])  # fmt: skip
def test_who_may_publish_on_a_run(role, stream, allowed):
    assert may(role, "publish", keys.run_key(RUN, stream)) is allowed


def test_only_workers_hold_worker_tokens_and_serve_jobs():
    token, job = keys.worker_token("numpy", "w0", "cpu0"), keys.job("w0", "ransac_hf")
    assert [r for r in ROLES if may(r, "token", token)] == ["worker"]
    assert [r for r in ROLES if may(r, "serve", job)] == ["worker"]
    assert may("tracker", "ask", job) and not may("api", "ask", job)


def test_api_and_viewer_only_subscribe_and_query():
    for role in ("api", "viewer"):
        assert set(ROLE_RIGHTS[role]) <= {"subscribe", "ask", "watch"}
        assert may(role, "subscribe", keys.poses(RUN))


def test_the_access_control_section_denies_by_default_one_subject_per_role():
    acl = access_control()
    assert acl["enabled"] and acl["default_permission"] == "deny"
    subjects = {s["id"]: s["cert_common_names"] for s in acl["subjects"]}
    assert subjects == {f"role-{r}": [r] for r in ROLES if ROLE_RIGHTS[r]}  # the router's certificate gets nothing
    rule_ids = {r["id"] for r in acl["rules"]}
    for p in acl["policies"]:
        assert set(p["rules"]) <= rule_ids
    puts = {r["id"]: r["key_exprs"] for r in acl["rules"] if r["messages"] == ["put"] and r["flows"] == ["ingress"]}
    assert puts["feeder-ingress-put"] == ["hetslam/run/*/frames"]
    assert puts["mapper-ingress-put"] == ["hetslam/run/*/map", "hetslam/*/map_points"]  # and the ROS 2 PointCloud2


def test_secrets_are_made_once_per_role_with_private_keys(tmp_path):
    d = tmp_path / "secrets"
    written = ensure_secrets(d, ("router", "localhost", "127.0.0.1"))
    assert len(written) == 2 + 2 * len(ROLES) + 1
    for role in ROLES:
        cert, key = role_paths(d, role)
        assert common_name(cert) == role
        assert stat.S_IMODE(key.stat().st_mode) == 0o600
    assert stat.S_IMODE((d / "ca-key.pem").stat().st_mode) == 0o600
    first = (d / "tracker.pem").read_bytes()
    (d / "viewer.pem").unlink()
    assert ensure_secrets(d) == [d / "viewer.pem", d / "viewer-key.pem"]  # only what is missing
    assert (d / "tracker.pem").read_bytes() == first
    with pytest.raises(ServiceConfigError, match="no nobody.pem"):
        role_paths(d, "nobody")
    (d / "ca-key.pem").unlink()  # the CA without its key: a new CA would not match the certificates
    with pytest.raises(ServiceConfigError, match="must both exist"):
        ensure_secrets(d)


def test_the_ca_key_can_be_kept_apart(tmp_path):
    d, ca = tmp_path / "secrets", tmp_path / "ca"
    ensure_secrets(d, ca_dir=ca)
    assert not (d / "ca-key.pem").exists() and (ca / "ca-key.pem").is_file()
    assert ensure_secrets(d, ca_dir=ca) == []


# lines of eclipse-zenoh 1.10's interceptor log (RUST_LOG=zenoh::net::routing::interceptor=trace), colours removed
_Z = "8815a3bb8181b856055d7475bb0b12bf"
_WHO = f"{_Z} on Interface(lo)+CertCommonName(feeder)+Transport(Tls)+{_Z}"
_T9 = "2026-12-21T17:20:33.694382Z TRACE rx-1 ThreadId(09) zenoh::net::routing::interceptor"
_T8 = "2026-12-21T17:20:33.694382Z TRACE rx-0 ThreadId(08) zenoh::net::routing::interceptor"
FILL = [f"{_T9}::access_control: ACL (ingress): caching permissions for `hetslam/run/x/keyframes` ...",
        f"{_T9}::access_control: {_WHO} is unauthorized to Query (ingress) on hetslam/run/x/keyframes",
        f"{_T9}::access_control: {_WHO} is unauthorized to Put (ingress) on hetslam/run/x/keyframes",
        f"{_T9}::access_control: {_WHO} is unauthorized to Declare Liveliness Subscriber (ingress) on hetslam/run/x/keyframes"]  # fmt: skip
CACHED_DROP = [f"{_T9}::access_control: Using cached result: {_Z} is unauthorized to Put (ingress) on hetslam/run/x/keyframes",
               f"{_T9}: Msg intercepted!"]  # fmt: skip
FRESH_DROP = [f"{_T8}::access_control: {_WHO} is unauthorized to Put (ingress) on hetslam/run/y/keyframes",
              f"{_T8}: Msg intercepted!"]  # fmt: skip
ALLOWED = f"{_T8}::access_control: {_WHO} is authorized to Put (ingress) on hetslam/run/y/frames"


def test_parse_decision_reads_role_message_flow_and_key():
    d = parse_decision(FRESH_DROP[0])
    assert d == {"verdict": "unauthorized", "zid": _Z, "role": "feeder", "message": "Put", "flow": "ingress",
                 "key": "hetslam/run/y/keyframes"}  # fmt: skip
    assert parse_decision(CACHED_DROP[0])["role"] is None  # a cached line names the session only
    assert parse_decision("2026 WARN zenoh::net::runtime: something else") is None


def test_only_decisions_followed_by_a_drop_are_counted():
    c = DenialCounter()
    for line in FILL:  # the cache fill evaluates every kind of message: no message was dropped
        assert c.feed(line)
    assert c.describe()["refused_ingress"] == 0
    for line in CACHED_DROP + FRESH_DROP + [ALLOWED]:
        assert c.feed(line)
    d = c.describe()
    assert d["refused_ingress"] == 2 and d["refused_egress"] == 0 and d["dropped_unattributed"] == 0
    assert d["refused"] == [{"role": "feeder", "flow": "ingress", "message": "Put", "count": 2}]
    assert not c.feed("2026 WARN zenoh::net::runtime: something else")  # passed on to stdout
    c.feed(f"{_T8}: Msg intercepted!")  # a drop with no refusal before it is counted, not attributed
    assert c.describe()["dropped_unattributed"] == 1


def test_hetslam_secrets_command_makes_the_missing_files(tmp_path, capsys):
    from hetslam.cli import main

    d = tmp_path / "s"
    assert main(["secrets", str(d), "--router-name", "router", "--ca-dir", str(tmp_path / "ca")]) == 0
    assert f"{d}: {2 + 2 * len(ROLES) + 1} files written" in capsys.readouterr().out  # the CA key too, in --ca-dir
    assert main(["secrets", str(d), "--ca-dir", str(tmp_path / "ca")]) == 0
    assert "0 files written" in capsys.readouterr().out


def test_a_flood_of_refusals_on_new_keys_keeps_the_counter_bounded(monkeypatch):
    import hetslam.services.denials as denials

    monkeypatch.setattr(denials, "MAX_KEYS", 8)
    c = DenialCounter()
    for i in range(50):
        c.feed(f"{_T8}::access_control: {_WHO} is unauthorized to Put (ingress) on hetslam/run/r{i}/keyframes")
        c.feed(f"{_T8}: Msg intercepted!")
    assert c.describe()["refused_ingress"] == 50
    assert len(c._per_key) == 9  # 8 keys, then one bucket for the others
