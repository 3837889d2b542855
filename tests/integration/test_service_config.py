"""Service config layering: YAML < HETSLAM_* environment < CLI, with errors that say where."""

import pytest

from hetslam.transport.errors import ServiceConfigError
from hetslam.transport.worker import build_parser, config_from_args


def test_yaml_then_env_then_cli(tmp_path):
    cfg = tmp_path / "w.yaml"
    cfg.write_text("worker_id: from-yaml\nconcurrency: 2\nqueue_limit: 3\nbackends: [numpy]\n")
    args = build_parser().parse_args(["--config", str(cfg), "--queue-limit", "9"])
    env = {"HETSLAM_WORKER_CONCURRENCY": "4", "HETSLAM_WORKER_CONNECT": "tcp/127.0.0.1:1,tcp/127.0.0.1:2"}
    c = config_from_args(args, env)
    assert (c.worker_id, c.concurrency, c.queue_limit, c.backends) == ("from-yaml", 4, 9, ["numpy"])
    assert c.connect == ["tcp/127.0.0.1:1", "tcp/127.0.0.1:2"]


def test_the_shipped_default_config_loads():
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "services" / "accel-worker" / "config.yaml"
    c = config_from_args(build_parser().parse_args(["--config", str(path)]), {})
    assert c.connect == ["tcp/127.0.0.1:7447"] and c.queue_limit == 8


def test_errors_name_the_field_and_the_source(tmp_path):
    cfg = tmp_path / "w.yaml"
    cfg.write_text("concurency: 2\n")
    with pytest.raises(ServiceConfigError, match=r"concurency: Extra inputs are not permitted \(from .*w.yaml\)"):
        config_from_args(build_parser().parse_args(["--config", str(cfg)]), {})
    with pytest.raises(ServiceConfigError, match=r"concurrency: .* \(from environment HETSLAM_WORKER_CONCURRENCY\)"):
        config_from_args(build_parser().parse_args([]), {"HETSLAM_WORKER_CONCURRENCY": "many"})
    with pytest.raises(ServiceConfigError, match="HETSLAM_WORKER_THREADS is not a setting"):
        config_from_args(build_parser().parse_args([]), {"HETSLAM_WORKER_THREADS": "2"})
    with pytest.raises(ServiceConfigError, match=r"concurrency: .* \(from CLI\)"):
        config_from_args(build_parser().parse_args(["--concurrency", "0"]), {})
