"""Subcommands `hetslam feed`, `hetslam up`, `hetslam run-services` and `hetslam secrets`.

This module imports nothing of the services extra at load time (the parser is built for every
command); each command checks for the extra first and says in one line what to install."""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

from hetslam.errors import DatasetError, HetslamError
from hetslam.tracking.extraction import ORB_BACKENDS
from hetslam.services.extra import require_services_extra
from hetslam.services.pacing import RATES, default_rate
from hetslam.transport.session import DEFAULT_ROUTER


def add_commands(sub: argparse._SubParsersAction) -> None:
    f = sub.add_parser("feed", help="publish a dataset, video or camera as the frames of a run (to a running topology)")
    f.add_argument("source", nargs="?", help="dataset folder, video file, ROS bag (with --topic), or camera index "
                                             "(N or camera:N); none with --ros2-in")
    f.add_argument("--run", help="run name (default: the source's name)")
    f.add_argument("--rate", choices=RATES,
                   help="realtime (the default for a camera): the source's frame rate, stale frames dropped "
                        "(DROPPED); max (the default for a dataset or video): as fast as the pipeline accepts, "
                        "each frame waits for the previous one's pose; native: realtime's earlier name")
    f.add_argument("--connect", default=DEFAULT_ROUTER, help=f"Zenoh router (default {DEFAULT_ROUTER})")
    f.add_argument("--max-frames", type=int)
    f.add_argument("--encoding", choices=["png", "raw"], default="png")
    f.add_argument("--frame-timeout-s", type=float, default=300.0)
    f.add_argument("--topic", help="a ROS bag's image topic (the ros extra; the tracker's settings give the camera)")
    f.add_argument("--ros2-in", metavar="TOPIC",
                   help="take the frames from a ROS 2 camera topic (sensor_msgs/Image) through zenoh-bridge-ros2dds "
                        "(Zenoh key = TOPIC without its '/'); ends when no image came for --ros2-idle-s (docs/ros.md)")
    f.add_argument("--ros2-compressed", action="store_true", help="--ros2-in carries sensor_msgs/CompressedImage")
    f.add_argument("--ros2-idle-s", type=float, default=10.0, help="--ros2-in: end after this long without an image")
    _secrets_arg(f, "feeder")
    f.set_defaults(func=cmd_feed)

    u = sub.add_parser("up", help="start router, workers, mapper, tracker and REST API on loopback; Ctrl-C stops all")
    _topology_args(u)
    u.add_argument("--no-restart", action="store_true",
                   help="stop every process when one dies (default: restart it after a backoff, docs/deploy.md)")
    u.add_argument("--secrets", help="with --secure: the certificates folder to use (made if missing; default "
                                     "<workdir>/secrets, or $HETSLAM_SECRETS)")
    u.set_defaults(func=cmd_up)

    r = sub.add_parser("run-services", help="drive a dataset through a running (or freshly started) service topology "
                                            "and print where the REST results are (`hetslam run --services`)")
    r.add_argument("dataset")
    r.add_argument("--run", help="run name (default: the dataset's name)")
    r.add_argument("--connect", help="a running topology's router; default: start a fresh topology")
    r.add_argument("--api", help="that topology's REST API (default http://127.0.0.1:8000)")
    r.add_argument("--rate", choices=RATES, default="max",
                   help="max (default): every frame tracked; realtime: at the dataset's timestamps, stale frames "
                        "dropped (`hetslam run --services --mode live`)")
    r.add_argument("--max-frames", type=int)
    r.add_argument("--topic", help="a ROS bag's image topic (the ros extra; --settings must give the camera)")
    r.add_argument("--keep", action="store_true", help="a fresh topology stays up until Ctrl-C after the run")
    r.add_argument("--out", help="write the run's results from the REST API there as `hetslam run` names them "
                                 "(trajectory.tum, keyframes.tum, map.ply, status.json)")
    r.add_argument("--eval", action="store_true", help="evaluate the trajectory against the dataset's ground truth "
                                                      "afterwards (needs --out)")
    r.add_argument("--no-progress", action="store_true", help="no progress line every 20 frames")
    r.add_argument("--invoked-as", default="hetslam run-services", help=argparse.SUPPRESS)  # messages of run --services
    _secrets_arg(r, "feeder")
    _topology_args(r)
    r.set_defaults(func=cmd_run_services)

    s = sub.add_parser("secrets", help="make a secure topology's CA, per-role certificates and API token in DIR "
                                       "(missing ones only; what `up --secure` and compose's certs service do)")
    s.add_argument("dir")
    s.add_argument("--router-name", action="append",
                   help="a name or address clients dial the router by, in its certificate (repeatable; "
                        "default localhost and 127.0.0.1)")
    s.add_argument("--ca-dir", help="keep the CA's key there instead of in DIR (a folder the services do not see)")
    s.set_defaults(func=cmd_secrets)


def _secrets_arg(p: argparse.ArgumentParser, role: str) -> None:
    p.add_argument("--secrets", help=f"a secure topology's certificates (default $HETSLAM_SECRETS): join the router "
                                     f"over mutual TLS as the {role} role (--connect tls/HOST:PORT)")


def cmd_secrets(args) -> int:
    from hetslam.transport.certificates import DEFAULT_ROUTER_NAMES, ensure_secrets

    written = ensure_secrets(args.dir, tuple(args.router_name or DEFAULT_ROUTER_NAMES), ca_dir=args.ca_dir)
    for path in written:
        print(f"wrote {path}")
    print(f"{args.dir}: {len(written)} files written, the others kept")
    return 0

def _topology_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--workers", type=int, default=2, help="accelerator workers (default 2)")
    p.add_argument("--workdir", help="logs and the store (default: a new temporary folder)")
    p.add_argument("--router-port", type=int, default=7447)
    p.add_argument("--api-port", type=int, default=8000)
    p.add_argument("--settings", default="KITTI04-12", help="ORB-SLAM2 settings of the runs (name or YAML)")
    p.add_argument("--backends", default="numpy", help="worker backends, comma-separated (default numpy)")
    p.add_argument("--realtime", action="store_true", help="the tracker never waits for the mapper")
    p.add_argument("--no-relocalization", action="store_true", help="the tracker stays LOST instead of relocalizing")
    p.add_argument("--no-loop-closing", action="store_true", help="the mapper does not detect and close loops")
    p.add_argument("--accel", choices=ORB_BACKENDS, default="auto",
                   help="where the tracker service extracts ORB (default auto: the fastest backend it finds)")
    p.add_argument("--vocabulary", help="ORB vocabulary file (.hsv) of the tracker and mapper (default: the shipped one)")
    p.add_argument("--ros2", action="store_true", help="tracker and mapper also publish ROS 2 messages for "
                                                       "zenoh-bridge-ros2dds: /hetslam/<run>/pose|path|tf|map_points "
                                                       "(docs/ros.md; needs the ros extra)")
    p.add_argument("--secure", action="store_true",
                   help="roles on the bus: <workdir>/secrets gets a CA, per-role certificates and the API token on first "
                        "start; the router listens on TLS only and enforces per-role access control")


def _topology(args):
    from hetslam.services.topology import Topology

    workdir = Path(args.workdir) if args.workdir else Path(tempfile.mkdtemp(prefix="hetslam-up-"))
    tracker_args = (("--realtime",) if args.realtime else ()) + (("--no-relocalization",) if args.no_relocalization else ())
    mapper_args = ("--no-loop-closing",) if args.no_loop_closing else ()
    if args.accel != "auto":
        tracker_args += ("--accel", args.accel)
    if args.vocabulary:
        tracker_args += ("--vocabulary", args.vocabulary)
        mapper_args += ("--vocabulary", args.vocabulary)
    if getattr(args, "ros2", False):
        tracker_args += ("--ros2",)
        mapper_args += ("--ros2",)
    return Topology(workdir, workers=args.workers, router_port=args.router_port, api_port=args.api_port,
                    settings=args.settings, worker_backends=args.backends, tracker_args=tracker_args,
                    mapper_args=mapper_args, secure=args.secure, secrets=getattr(args, "secrets", None))


def _progress(summary, index, state):
    if index % 20 == 0:
        print(f"  frame {index}: {state}", file=sys.stderr, flush=True)


def cmd_feed(args) -> int:
    require_services_extra("hetslam feed")
    from hetslam.services.feed import default_run_name, feed, summary_lines
    from hetslam.transport.session import open_session

    if (args.source is None) == (args.ros2_in is None):
        raise HetslamError("hetslam feed: give a SOURCE or --ros2-in TOPIC (one of them)")
    ros2_in = None
    if args.ros2_in:
        ros2_in = dict(topic=args.ros2_in, compressed=args.ros2_compressed, idle_s=args.ros2_idle_s)
    source = args.source or f"ros2:{args.ros2_in}"
    session = open_session("client", [args.connect], role="feeder", secrets=args.secrets)
    try:
        s = feed(session, source, args.run or default_run_name(source),
                 rate=args.rate or ("realtime" if ros2_in else default_rate(source)), max_frames=args.max_frames,
                 encoding=args.encoding, frame_timeout_s=args.frame_timeout_s, progress=_progress,
                 topic=args.topic, ros2_in=ros2_in)  # fmt: skip
    finally:
        session.close()
    for line in summary_lines(s):
        print(line)
    return 0


def _wait_for_stop(topology, stop, supervised: bool = False) -> None:
    """Until SIGTERM / Ctrl-C (stop: a StopSignal); unsupervised, also until a child dies
    (supervised: it is restarted)."""
    while not stop.wait(1.0):
        if supervised:
            continue
        dead = [n for n, s in topology.services.items() if not s.alive()]
        if dead:
            print(f"hetslam up: {dead[0]} exited (see {topology.services[dead[0]].log_path}); stopping", file=sys.stderr)
            return
    print(f"hetslam up: {stop.received}, stopping", file=sys.stderr)


def _print_topology(t) -> None:
    print(f"router   {t.endpoint}\nREST API {t.api_url}  (GET /runs, /workers, /docs)\nstore    {t.db}\nlogs     {t.logs}")
    if t.secrets is not None:
        print(f"secrets  {t.secrets}  (join with --secrets {t.secrets} --connect {t.endpoint}; "
              f"API token in {t.secrets}/api-token)")
    for line in t.describe():
        print(line)
    sys.stdout.flush()


def cmd_up(args) -> int:
    require_services_extra("hetslam up")
    from hetslam.services.process import StopSignal

    stop = StopSignal()  # before anything starts: a SIGTERM from then on stops every process cleanly
    t = _topology(args)
    t.start()
    try:
        _print_topology(t)
        supervised = not args.no_restart
        if supervised:
            t.start_supervisor()
        print("Ctrl-C or SIGTERM stops every process" + ("; a process that dies is restarted" if supervised else ""),
              flush=True)  # fmt: skip
        _wait_for_stop(t, stop, supervised)
    finally:
        codes = t.stop()
    print("stopped: " + ", ".join(f"{n} {c}" for n, c in codes.items()))
    return 0


def cmd_run_services(args) -> int:
    require_services_extra(args.invoked_as)
    from hetslam.services.feed import default_run_name, feed, summary_lines
    from hetslam.transport.session import open_session

    if args.eval and not args.out:
        raise HetslamError(f"{args.invoked_as} --eval evaluates the fetched trajectory: pass --out DIR")
    if args.topic and not args.connect:
        _check_camera_in_settings(args)
    groundtruth = None
    if args.eval:
        from hetslam.io import open_dataset

        groundtruth = open_dataset(args.dataset, topic=args.topic).groundtruth_path
        if groundtruth is None:
            raise DatasetError(f"{args.dataset}: no ground truth found to evaluate against")
    run = args.run or default_run_name(args.dataset)
    t = None
    secrets = args.secrets
    if args.connect:
        endpoint, api = args.connect, args.api or "http://127.0.0.1:8000"
    else:
        t = _topology(args)
        t.start()
        _print_topology(t)
        endpoint, api, secrets = t.endpoint, t.api_url, t.secrets or secrets
    if secrets and not os.environ.get("HETSLAM_API_TOKEN"):
        from hetslam.transport.certificates import TOKEN_FILE, read_token

        if (Path(secrets) / TOKEN_FILE).is_file():
            os.environ["HETSLAM_API_TOKEN"] = read_token(secrets)  # for the REST requests of --out (results._get)
    try:
        session = open_session("client", [endpoint], role="feeder", secrets=secrets)
        try:
            s = feed(session, args.dataset, run, rate=args.rate, max_frames=args.max_frames,
                     progress=None if args.no_progress else _progress, topic=args.topic)
        finally:
            session.close()
        for line in summary_lines(s):
            print(line)
        print(f"results:\n  {api}/runs/{run}/trajectory?format=tum\n  {api}/runs/{run}/keyframes\n"
              f"  {api}/runs/{run}/map?format=ply\n  {api}/runs/{run}/status\n  {api}/workers")
        if args.out:
            _write_outputs(api, run, s, Path(args.out), groundtruth)
        if t is not None:
            print(f"  store {t.db} (readable after the topology stops: python -m hetslam.api --db {t.db})")
            if args.keep:
                from hetslam.services.process import StopSignal

                stop = StopSignal()
                print("topology stays up; Ctrl-C stops it", flush=True)
                _wait_for_stop(t, stop)
    finally:
        if t is not None:
            t.stop()
    return 0


def _check_camera_in_settings(args) -> None:
    """The services take the camera from their settings file only (frames carry no intrinsics): a
    bag's CameraInfo cannot stand in for it there, as it does for `hetslam run BAG`."""
    from hetslam.io import find_settings, load_settings
    from hetslam.io.settings import MissingSettingError

    try:
        load_settings(find_settings(args.settings))
    except MissingSettingError as exc:
        raise HetslamError(f"{args.invoked_as} {args.dataset} --topic {args.topic}: the services take the camera from "
                           f"--settings only ({exc}); a bag's CameraInfo does not reach them: put the camera into the "
                           "settings file, or run without --services") from None


def _write_outputs(api: str, run: str, summary, out: Path, groundtruth: Path | None) -> None:
    from hetslam.eval.cli import evaluate_into
    from hetslam.services.results import fetch_outputs

    last = max(summary.outcomes) if summary.outcomes else -1
    files = fetch_outputs(api, run, out, last)
    for name, path in files.items():
        print(f"  {name:11s} {path}")
    if groundtruth is not None:
        posed = sum(1 for line in files["trajectory"].read_text().splitlines() if line and not line.startswith("#"))
        if posed < 3:
            print(f"not evaluated: only {posed} frames have a pose")
        else:
            evaluate_into(files["trajectory"], groundtruth, out)
