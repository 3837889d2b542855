"""The viewer's process (hetslam.viewer.observer.ViewerProcess starts it): pickled items on stdin, each
after its 8-byte length, into a rerun recording; at the end of stdin the final map, a flush, and one
JSON line of stats on stdout.

It runs at idle CPU priority (Linux SCHED_IDLE: only CPU time no other process wants; elsewhere
nice 10), so that it never takes CPU from tracking and mapping: on a busy box it falls behind and
the run's side drops frames to it instead.

    python -m hetslam.viewer.child --run NAME [--save FILE.rrd] [--spawn] [--priority idle|nice|normal]"""

from __future__ import annotations

import argparse
import json
import logging
import os
import pickle
import signal
import struct
import sys
import time

from hetslam.viewer.drop_queue import FRAME

log = logging.getLogger("hetslam.viewer")
_LEN = struct.Struct("<Q")


def write_pickled(stream, data: bytes) -> None:
    """An item already pickled (a (kind, item) pair): its length, then the bytes."""
    stream.write(_LEN.pack(len(data)))
    stream.write(data)
    stream.flush()


def write_item(stream, item) -> None:
    write_pickled(stream, pickle.dumps(item, protocol=pickle.HIGHEST_PROTOCOL))


def read_item(stream):
    """The next item, or None at the end of the stream."""
    head = stream.read(_LEN.size)
    if len(head) < _LEN.size:
        return None
    (n,) = _LEN.unpack(head)
    data = stream.read(n)
    if len(data) < n:
        return None
    return pickle.loads(data)


def lower_priority(priority: str, nice: int = 10) -> str:
    """Lower this process's CPU priority ("idle": SCHED_IDLE where the OS has it, else nice; "nice": nice
    by `nice`; "normal": unchanged). Before rerun starts its threads: they inherit it. Returns what was set."""
    if priority == "idle" and hasattr(os, "sched_setscheduler") and hasattr(os, "SCHED_IDLE"):
        try:
            os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
            return "idle"
        except OSError:
            pass
    if priority in ("idle", "nice") and nice:
        os.nice(nice)
        return f"nice {nice}"
    return "normal"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", required=True)
    ap.add_argument("--save")
    ap.add_argument("--spawn", action="store_true")
    ap.add_argument("--priority", choices=["idle", "nice", "normal"], default="idle",
                    help="this process's CPU priority (default idle: SCHED_IDLE on Linux, nice elsewhere): on a "
                         "busy box the tracker and the mapper go first and the viewer drops frames instead")
    ap.add_argument("--nice", type=int, default=10, help="the niceness for --priority nice (default 10)")
    args = ap.parse_args(argv)
    priority = lower_priority(args.priority, args.nice)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C goes to the run, which then ends the viewer's input
    from hetslam.viewer.observer import open_recording
    from hetslam.viewer.rerun_log import RerunSink, warm_up

    rr, rec = open_recording(args.run, save=args.save, spawn=args.spawn)
    sink = RerunSink(rec, rr)
    warm_up(rr)
    errors, busy = 0, {}
    t0 = time.process_time()
    stdin = sys.stdin.buffer
    while True:
        got = read_item(stdin)
        if got is None:
            break
        kind, item = got
        tk = time.thread_time()
        try:
            if kind == FRAME:
                sink.frame(item)
            elif isinstance(item, tuple) and item and item[0] == "start":
                sink.start(item[1], item[2])
            else:
                sink.map_message(item)
        except Exception:  # one bad item must not end the recording
            errors += 1
            if errors <= 3:
                log.exception("viewer: logging a %s item failed", kind)
        name = kind if kind == FRAME else type(item).__name__
        busy[name] = busy.get(name, 0.0) + time.thread_time() - tk
    try:
        sink.log_map(force=True)
    except Exception:
        log.exception("viewer: logging the final map failed")
    rec.flush()
    rec.disconnect()
    print(json.dumps({"frames_logged": sink.frames_logged, "map_logs": sink.map_logs, "errors": errors,
                      "cpu_s": time.process_time() - t0, "priority": priority, "thread_cpu_s": busy, "map_log_s": sink.map_log_s}),
          flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
