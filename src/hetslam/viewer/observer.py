"""The viewer as a run observer (hetslam.system.observer.RunObserver): the tracking thread only queues.

Both observers put what they are handed in a DropQueue (never blocking; frames are dropped first when
the viewer falls behind, and counted) and return. ViewerProcess (what --view / --rerun-save use)
hands the items to a process of its own that logs to rerun, so the viewer never holds the run's
interpreter lock; RerunObserver logs from a thread in the run's process (for embedding, where a
second process is unwanted; its logging shares the interpreter lock with tracking)."""

from __future__ import annotations

import logging
import threading
import time

from hetslam.viewer.drop_queue import FRAME, MAP, DropQueue
from hetslam.viewer.extra import import_rerun
from hetslam.viewer.rerun_log import RerunSink, warm_up

log = logging.getLogger("hetslam.viewer")

APP_ID = "hetslam"


def open_recording(run: str, save: str | None = None, spawn: bool = False, command: str = "hetslam --view"):
    """A rerun RecordingStream for a run, writing to `save` (.rrd) and/or a spawned viewer."""
    rr = import_rerun(command)
    # one recording per run started: a viewer left open shows a rerun of the same dataset beside the first
    rec = rr.RecordingStream(APP_ID, recording_id=f"{run}-{time.strftime('%Y%m%dT%H%M%S')}")
    sinks = []
    if spawn:
        rr.spawn(connect=False)  # the native viewer, listening on rerun's default gRPC port
        sinks.append(rr.GrpcSink())
    if save:
        sinks.append(rr.FileSink(str(save)))
    if sinks:
        from hetslam.viewer.layout import default_blueprint

        rec.set_sinks(*sinks, default_blueprint=default_blueprint())
    return rr, rec


class _QueuedObserver:
    """The tracking thread's side of both observers: put into self.queue (a DropQueue) and return."""

    queue: DropQueue

    def on_start(self, run: str, camera) -> None:
        self.queue.put(MAP, ("start", run, camera))

    def on_frame(self, view) -> None:
        self.queue.put(FRAME, view)

    def on_map_message(self, msg, prepared=None) -> None:
        self.queue.put(MAP, msg)


class RerunObserver(_QueuedObserver):
    def __init__(self, rr, rec, capacity: int = 32, images: bool = True) -> None:
        self.rr, self.rec = rr, rec
        self.sink = RerunSink(rec, rr)
        if rr is not None:
            warm_up(rr)  # before the run: its first conversions import modules under the interpreter lock
        self.queue = DropQueue(capacity)
        self.images = images
        self.errors = 0
        self.busy_s = 0.0  # CPU time of the viewer's thread (what it can take from tracking at most)
        self._thread = threading.Thread(target=self._run, name="hetslam-viewer", daemon=True)
        self._thread.start()

    # ---- the viewer's thread -----------------------------------------------------------------------
    def _run(self) -> None:
        while True:
            got = self.queue.get()
            if got is None:
                return
            kind, item = got
            t0 = time.thread_time()
            try:
                if kind == FRAME:
                    if not self.images and item.image is not None:
                        from dataclasses import replace

                        item = replace(item, image=None)
                    self.sink.frame(item)
                elif isinstance(item, tuple) and item and item[0] == "start":
                    self.sink.start(item[1], item[2])
                else:
                    self.sink.map_message(item)
            except Exception:  # the viewer must never take the run down with it
                self.errors += 1
                if self.errors <= 3:
                    log.exception("viewer: logging a %s item failed", kind)
            self.busy_s += time.thread_time() - t0

    def close(self, timeout_s: float = 60.0) -> None:
        """Log what is queued and the final map, then flush and end the recording."""
        self.queue.close()
        self._thread.join(timeout_s)
        try:
            self.sink.log_map(force=True)
        except Exception:
            log.exception("viewer: logging the final map failed")
        d, n = self.queue.dropped, max(self.sink.frames_logged, 1)
        log.info("viewer: dropped %d frame and %d map items of %d / %d; %d frames logged, %.2f ms CPU per frame "
                 "in the viewer's thread", d[FRAME], d[MAP], self.queue.put_count[FRAME], self.queue.put_count[MAP],
                 self.sink.frames_logged, self.busy_s * 1e3 / n)
        self.rec.flush()
        self.rec.disconnect()



class Prepared:
    """A map item the mapper's process made ready for the viewer's (model.pickled_map_item): forwarded as is."""

    __slots__ = ("data",)

    def __init__(self, data: bytes) -> None:
        self.data = data


class ViewerProcess(_QueuedObserver):
    """The viewer as a run observer in a process of its own (what `--view` / `--rerun-save` use).

    The tracking thread only puts items into a DropQueue; a sender thread here pickles them down a
    pipe to a child interpreter (`python -m hetslam.viewer.child`, a plain subprocess: any script may
    start it, no __main__ guard needed) that owns the rerun recording and does all the logging, so the
    viewer's work never holds this process's interpreter lock. Map updates come cut down and pickled
    by the mapper's process (map_update_preparer) and are forwarded as those bytes. The child runs at idle CPU priority (child.py), so on
    a busy box it falls behind instead of taking CPU from tracking and mapping: the pipe fills, the
    sender waits, the queue fills and frames are dropped first (counted)."""

    def __init__(self, run: str, save: str | None = None, spawn: bool = False, capacity: int = 32,
                 command: str = "hetslam --view", priority: str = "idle") -> None:
        import subprocess
        import sys

        import_rerun(command)  # the missing extra is reported here, in one line, before any work
        argv = [sys.executable, "-m", "hetslam.viewer.child", "--run", run]
        argv += ["--save", str(save)] if save else []
        argv += ["--spawn"] if spawn else []
        argv += ["--priority", priority]
        self._proc = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        self.queue = DropQueue(capacity)
        self.stats: dict = {}
        self.prepared = 0  # map updates that came prepared by the mapper's process
        self.send_errors = 0
        self._thread = threading.Thread(target=self._send_loop, name="hetslam-viewer-send", daemon=True)
        self._thread.start()

    # The mapper's process cuts each of its map updates down to what is drawn and pickles that
    # (model.pickled_map_item): done here, it took ~1 ms of this process's CPU per update, beside tracking.
    map_update_preparer = "hetslam.viewer.model:pickled_map_item"

    def on_map_message(self, msg, prepared=None) -> None:
        if prepared is not None:
            self.prepared += 1
        self.queue.put(MAP, msg if prepared is None else Prepared(prepared))

    def _send_loop(self) -> None:
        from hetslam.viewer.child import write_item, write_pickled
        from hetslam.viewer.model import compact

        while True:
            got = self.queue.get()
            if got is None:
                return
            kind, item = got
            try:
                if isinstance(item, Prepared):
                    write_pickled(self._proc.stdin, item.data)
                    continue
                if kind == MAP:  # a map message pickled whole (descriptors, keypoints) costs ~20x its MapDelta
                    item = compact(item) or item
                write_item(self._proc.stdin, (kind, item))
            except (OSError, ValueError) as exc:  # the viewer process is gone: the run goes on without it
                self.send_errors += 1
                if self.send_errors == 1:
                    log.warning("viewer: the viewer process stopped taking items (%s); the run goes on", exc)

    def close(self, timeout_s: float = 120.0) -> None:
        """Hand over what is queued, let the child log the final map and end the recording."""
        import json

        self.queue.close()
        self._thread.join(timeout_s)
        try:  # closes the child's stdin (the end of items): it logs the final map, flushes, reports
            out, _ = self._proc.communicate(timeout=timeout_s)
            lines = out.decode().strip().splitlines()
            self.stats = json.loads(lines[-1]) if lines else {}
        except Exception as exc:  # a viewer that hangs or dies must not fail the run
            log.warning("viewer: the viewer process did not end cleanly (%s)", exc)
            self._proc.kill()
        d, st = self.queue.dropped, self.stats
        n = max(st.get("frames_logged", 0), 1)
        log.info("viewer: dropped %d frame and %d map items of %d / %d; %d frames logged, %.2f ms CPU per frame "
                 "in the viewer's process (priority %s); %d map updates prepared by the mapper's process",
                 d[FRAME], d[MAP], self.queue.put_count[FRAME], self.queue.put_count[MAP], st.get("frames_logged", 0),
                 st.get("cpu_s", 0.0) * 1e3 / n, st.get("priority", "?"), self.prepared)
