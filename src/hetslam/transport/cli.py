"""Subcommands `hetslam feed`, `hetslam up` and `hetslam run-services`."""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from hetslam.transport.feed import RATES, default_run_name, feed, summary_lines
from hetslam.transport.session import DEFAULT_ROUTER


def add_commands(sub: argparse._SubParsersAction) -> None:
    f = sub.add_parser("feed", help="publish a dataset, video or camera as the frames of a run (to a running topology)")
    f.add_argument("source", help="dataset folder, video file, or camera index (N or camera:N)")
    f.add_argument("--run", help="run name (default: the source's name)")
    f.add_argument("--rate", choices=RATES, default="max",
                   help="max (default): as fast as the pipeline accepts (each frame waits for the previous one's "
                        "pose); native: the source's frame rate, stale frames dropped")
    f.add_argument("--connect", default=DEFAULT_ROUTER, help=f"Zenoh router (default {DEFAULT_ROUTER})")
    f.add_argument("--max-frames", type=int)
    f.add_argument("--encoding", choices=["png", "raw"], default="png")
    f.add_argument("--frame-timeout-s", type=float, default=300.0)
    f.set_defaults(func=cmd_feed)

    u = sub.add_parser("up", help="start router, workers, mapper, tracker and REST API on loopback; Ctrl-C stops all")
    _topology_args(u)
    u.set_defaults(func=cmd_up)

    r = sub.add_parser("run-services", help="drive a dataset through a running (or freshly started) service topology "
                                            "and print where the REST results are (`hetslam run --services`)")
    r.add_argument("dataset")
    r.add_argument("--run", help="run name (default: the dataset's name)")
    r.add_argument("--connect", help="a running topology's router; default: start a fresh topology")
    r.add_argument("--api", help="that topology's REST API (default http://127.0.0.1:8000)")
    r.add_argument("--rate", choices=RATES, default="max")
    r.add_argument("--max-frames", type=int)
    r.add_argument("--keep", action="store_true", help="a fresh topology stays up until Ctrl-C after the run")
    _topology_args(r)
    r.set_defaults(func=cmd_run_services)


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


def _topology(args):
    from hetslam.transport.topology import Topology

    workdir = Path(args.workdir) if args.workdir else Path(tempfile.mkdtemp(prefix="hetslam-up-"))
    return Topology(workdir, workers=args.workers, router_port=args.router_port, api_port=args.api_port,
                    settings=args.settings, worker_backends=args.backends,
                    tracker_args=(("--realtime",) if args.realtime else ())
                    + (("--no-relocalization",) if args.no_relocalization else ()),
                    mapper_args=("--no-loop-closing",) if args.no_loop_closing else ())  # fmt: skip


def _progress(summary, index, state):
    if index % 20 == 0:
        print(f"  frame {index}: {state}", file=sys.stderr, flush=True)


def cmd_feed(args) -> int:
    from hetslam.transport.session import open_session

    session = open_session("client", [args.connect])
    try:
        s = feed(session, args.source, args.run or default_run_name(args.source), rate=args.rate, max_frames=args.max_frames,
                 encoding=args.encoding, frame_timeout_s=args.frame_timeout_s, progress=_progress)  # fmt: skip
    finally:
        session.close()
    for line in summary_lines(s):
        print(line)
    return 0


def _wait_for_stop(topology) -> None:
    from hetslam.transport.service import StopSignal

    stop = StopSignal()
    while not stop.wait(1.0):
        dead = [n for n, s in topology.services.items() if not s.alive()]
        if dead:
            print(f"hetslam up: {dead[0]} exited (see {topology.services[dead[0]].log_path}); stopping", file=sys.stderr)
            return
    print(f"hetslam up: {stop.received}, stopping", file=sys.stderr)


def _print_topology(t) -> None:
    print(f"router   {t.endpoint}\nREST API {t.api_url}  (GET /runs, /workers, /docs)\nstore    {t.db}\nlogs     {t.logs}")
    for line in t.describe():
        print(line)
    sys.stdout.flush()


def cmd_up(args) -> int:
    t = _topology(args)
    t.start()
    try:
        _print_topology(t)
        print("Ctrl-C or SIGTERM stops every process", flush=True)
        _wait_for_stop(t)
    finally:
        codes = t.stop()
    print("stopped: " + ", ".join(f"{n} {c}" for n, c in codes.items()))
    return 0


def cmd_run_services(args) -> int:
    from hetslam.transport.session import open_session

    run = args.run or default_run_name(args.dataset)
    t = None
    if args.connect:
        endpoint, api = args.connect, args.api or "http://127.0.0.1:8000"
    else:
        t = _topology(args)
        t.start()
        _print_topology(t)
        endpoint, api = t.endpoint, t.api_url
    try:
        session = open_session("client", [endpoint])
        try:
            s = feed(session, args.dataset, run, rate=args.rate, max_frames=args.max_frames, progress=_progress)
        finally:
            session.close()
        for line in summary_lines(s):
            print(line)
        print(f"results:\n  {api}/runs/{run}/trajectory?format=tum\n  {api}/runs/{run}/keyframes\n"
              f"  {api}/runs/{run}/map?format=ply\n  {api}/runs/{run}/status\n  {api}/workers")
        if t is not None:
            print(f"  store {t.db} (readable after the topology stops: python -m hetslam.api --db {t.db})")
            if args.keep:
                print("topology stays up; Ctrl-C stops it", flush=True)
                _wait_for_stop(t)
    finally:
        if t is not None:
            t.stop()
    return 0
