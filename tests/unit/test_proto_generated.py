"""The checked-in hetslam.transport.proto_gen is what protoc makes of proto/ today."""

from pathlib import Path

import pytest

from hetslam.transport import proto_build

pytest.importorskip("grpc_tools", reason="grpcio-tools (the 'dev' extra) provides protoc; not installed")


def test_generated_code_is_current(tmp_path: Path):
    written = proto_build.generate(tmp_path)
    fresh = {p.name: p.read_text() for p in written}
    checked_in = {p.name: p.read_text() for p in proto_build.GENERATED_DIR.glob("*_pb2.py*")}
    assert sorted(fresh) == sorted(checked_in), "run: python -m hetslam.transport.proto_build"
    stale = [name for name in fresh if fresh[name] != checked_in[name]]
    assert not stale, f"{stale} out of date; run: python -m hetslam.transport.proto_build"


def test_every_schema_generates_a_module():
    names = {p.stem for p in proto_build.proto_files()}
    assert {"common", "frames", "slam", "accel"} <= names
    for name in names:
        assert (proto_build.GENERATED_DIR / f"{name}_pb2.py").exists()
