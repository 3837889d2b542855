"""Service config layering: YAML < HETSLAM_* environment < CLI, with errors that say where."""

import pytest

from hetslam.transport.errors import ServiceConfigError
from hetslam.services.accel_worker import build_parser, config_from_args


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


def _service_config(module, model, argv):
    """A service's config from its own parser and flags alone (no YAML, no environment)."""
    from hetslam.services.config import load_config

    args = module.build_parser().parse_args(argv)
    return load_config(model, None, module.ENV_PREFIX, {k: v for k, v in vars(args).items() if k != "config"}, {})


def test_topology_flags_reach_the_tracker_and_mapper_configs(tmp_path):
    """`hetslam run-services / up --no-loop-closing --no-relocalization` end up in the services' configs."""
    from hetslam.cli import build_parser as hetslam_parser
    from hetslam.services import cli as service_cli
    from hetslam.services import mapper as mapper_service, tracker as tracker_service

    args = hetslam_parser().parse_args(["run-services", "DATA", "--workdir", str(tmp_path), "--no-loop-closing",
                                        "--no-relocalization", "--realtime"])
    topo = service_cli._topology(args)
    assert topo.mapper_args == ("--no-loop-closing",)
    assert topo.tracker_args == ("--realtime", "--no-relocalization")
    assert _service_config(mapper_service, mapper_service.MapperServiceConfig, list(topo.mapper_args)).loop_closing is False
    assert _service_config(tracker_service, tracker_service.TrackerServiceConfig, list(topo.tracker_args)).relocalization is False
    plain = service_cli._topology(hetslam_parser().parse_args(["up", "--workdir", str(tmp_path)]))
    assert plain.mapper_args == () and plain.tracker_args == ()
    assert _service_config(mapper_service, mapper_service.MapperServiceConfig, []).loop_closing is True
    assert _service_config(tracker_service, tracker_service.TrackerServiceConfig, []).relocalization is True


def test_the_mapper_takes_the_local_ba_solver():
    from hetslam.services.mapper import MapperServiceConfig, build_parser
    from hetslam.system.components import DEFAULTS

    assert MapperServiceConfig().ba_solver == DEFAULTS.ba_solver
    assert MapperServiceConfig(ba_solver="schur").ba_solver == "schur"
    with pytest.raises(ValueError, match="ba_solver"):
        MapperServiceConfig(ba_solver="ceres")
    assert build_parser().parse_args(["--ba-solver", "schur"]).ba_solver == "schur"
