"""`hetslam view RUN`: a stored run, a running services run, or a recording, in the rerun viewer.

    hetslam view RUN --db runs.db                  replay a run of the services' store
    hetslam view RUN --connect tcp/127.0.0.1:7447  watch a run of a running topology (until Ctrl-C)
    hetslam view FILE.rrd                          open a recording (hetslam run --rerun-save)
Where it goes: the native viewer (spawned; default), `--web` (rerun's web viewer served over HTTP,
bound to 127.0.0.1 unless --bind says otherwise, until Ctrl-C or --for), `--rerun-save FILE.rrd`.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from pathlib import Path

from hetslam.errors import HetslamError


def add_commands(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("view", help="show a stored run, a running services run or a .rrd recording in the rerun viewer "
                                    "(needs the viewer extra)")
    p.add_argument("run", help="the run's name (with --db and/or --connect), or a .rrd file")
    p.add_argument("--db", help="the services' SQLite store to replay the run from (e.g. WORKDIR/runs.db)")
    p.add_argument("--connect", metavar="ENDPOINT",
                   help="a Zenoh router of a running topology (e.g. tcp/127.0.0.1:7447): show the run live, until "
                        "Ctrl-C or --for (needs the services extra too); with --db, the store's loops are shown too")
    p.add_argument("--no-images", action="store_true", help="with --connect: do not subscribe to the run's frames")
    p.add_argument("--web", action="store_true", help="serve rerun's web viewer instead of spawning the native one")
    p.add_argument("--bind", default="127.0.0.1",
                   help="--web: the address to listen on (default 127.0.0.1: this machine only; 0.0.0.0 for others)")
    p.add_argument("--web-port", type=int, default=9090, help="--web: the web viewer's HTTP port (default 9090)")
    p.add_argument("--grpc-port", type=int, default=9876, help="--web: the port the data is served on (default 9876)")
    p.add_argument("--rerun-save", metavar="FILE.rrd", help="write the recording to FILE.rrd (no viewer unless --web)")
    p.add_argument("--secrets", help="with --connect to a secure topology: its certificates folder (default "
                                     "$HETSLAM_SECRETS); joins the router over mutual TLS as the viewer role")
    p.add_argument("--for", dest="for_s", type=float, metavar="SECONDS",
                   help="stop after this many seconds (--web, --connect; default: until Ctrl-C)")
    p.set_defaults(func=cmd_view)


def cmd_view(args) -> int:
    from hetslam.viewer.extra import import_rerun

    rr = import_rerun("hetslam view")
    # SIGTERM (`docker stop`, a supervisor) ends it as Ctrl-C does: the counts printed, the recording
    # flushed; by default it would kill the process with neither
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    recording = Path(args.run) if args.run.endswith(".rrd") else None
    if recording is None and not args.db and not args.connect:
        raise HetslamError(f"hetslam view {args.run}: say where the run is: --db STORE (replay) and/or --connect "
                           "ENDPOINT (live), or give a .rrd file")
    if recording is not None and not recording.is_file():
        raise HetslamError(f"hetslam view: recording {recording} does not exist")
    if args.db and not args.connect and not Path(args.db).is_file():
        raise HetslamError(f"hetslam view: --db {args.db} does not exist")
    run = recording.stem if recording is not None else args.run
    rec = rr.RecordingStream("hetslam", recording_id=run)
    sinks = [rr.FileSink(str(args.rerun_save))] if args.rerun_save else []
    url = None
    if args.web:
        from hetslam.viewer.layout import default_blueprint

        url = rec.serve_relay(bind_ip=args.bind, grpc_port=args.grpc_port, default_blueprint=default_blueprint())
        rr.serve_web_viewer(bind_ip=args.bind, web_port=args.web_port, open_browser=False, connect_to=url)
        print(f"web viewer: http://{args.bind}:{args.web_port}/?url={url}", flush=True)
        if sinks:  # the served stream and the file both
            sinks.append(rr.GrpcSink(url))
    elif not sinks:
        rr.spawn(connect=False)
        sinks.append(rr.GrpcSink())
    if sinks:
        from hetslam.viewer.layout import default_blueprint

        rec.set_sinks(*sinks, default_blueprint=default_blueprint())
    try:
        served = _feed(rr, rec, run, args, recording)
        if args.web and not served:  # a replay or a recording: keep serving the page after it
            _serve(args.for_s)
    finally:
        rec.flush()
        if not args.web:
            rec.disconnect()
    return 0


def _feed(rr, rec, run: str, args, recording: Path | None) -> bool:
    """Log the run into rec; True when it has served until the end already (a live attachment)."""
    from hetslam.viewer.rerun_log import RerunSink

    if recording is not None:
        rec.log_file_from_path(recording)
        print(f"recording {recording} loaded", file=sys.stderr)
        return False
    sink = RerunSink(rec, rr)
    if args.connect:
        _attach(args, run, sink, args.db)
        return True
    from hetslam.store import SqliteStore
    from hetslam.viewer.replay import replay_store

    counts = replay_store(SqliteStore(args.db, readonly=True), run, sink)
    print(f"replayed run {run}: " + ", ".join(f"{v} {k}" for k, v in counts.items()), file=sys.stderr)
    return False


def _attach(args, run: str, sink, store_path) -> None:
    from hetslam.services.extra import require_services_extra

    require_services_extra("hetslam view --connect")
    from hetslam.transport.session import open_session
    from hetslam.viewer.attach import ZenohAttachment

    session = open_session("client", connect=[args.connect], role="viewer", secrets=args.secrets)
    att = ZenohAttachment(session, run, sink, images=not args.no_images, store_path=store_path)
    try:
        print(f"watching run {run} on {args.connect} (Ctrl-C to stop)", file=sys.stderr, flush=True)
        _serve(args.for_s)
    except KeyboardInterrupt:  # one that came before _serve was waiting
        pass
    finally:
        att.close()
        session.close()
        print(f"received: {att.received}; dropped by the viewer: {dict(att.queue.dropped)}", file=sys.stderr)


def _serve(for_s: float | None) -> None:
    """Keep the process (and the servers in it) up until Ctrl-C (or SIGTERM, see cmd_view) or for_s seconds."""
    end = None if for_s is None else time.monotonic() + for_s
    try:
        while end is None or time.monotonic() < end:
            time.sleep(0.2 if end is None else max(0.0, min(0.2, end - time.monotonic())))
    except KeyboardInterrupt:
        pass
