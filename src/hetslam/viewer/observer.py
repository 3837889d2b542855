"""The viewer as a run observer: the tracking thread only queues, a thread of its own logs to rerun.

RerunObserver implements hetslam.system.observer.RunObserver. on_frame / on_map_message put the
item in a DropQueue (never blocking; frames are dropped first when the viewer falls behind, and
counted) and return; the viewer thread turns items into rerun log calls (viewer/rerun_log.py), and
rerun itself encodes and writes from its own threads."""

from __future__ import annotations

import logging
import threading
import time

from hetslam.viewer.drop_queue import FRAME, MAP, DropQueue
from hetslam.viewer.extra import import_rerun
from hetslam.viewer.rerun_log import RerunSink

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


class RerunObserver:
    def __init__(self, rr, rec, capacity: int = 32, images: bool = True) -> None:
        self.rr, self.rec = rr, rec
        self.sink = RerunSink(rec, rr)
        self.queue = DropQueue(capacity)
        self.images = images
        self.errors = 0
        self._thread = threading.Thread(target=self._run, name="hetslam-viewer", daemon=True)
        self._thread.start()

    # ---- the run's side (tracking thread): queue and return --------------------------------------
    def on_start(self, run: str, camera) -> None:
        self.queue.put(MAP, ("start", run, camera))

    def on_frame(self, view) -> None:
        self.queue.put(FRAME, view)

    def on_map_message(self, msg) -> None:
        self.queue.put(MAP, msg)

    # ---- the viewer's thread -----------------------------------------------------------------------
    def _run(self) -> None:
        while True:
            got = self.queue.get()
            if got is None:
                return
            kind, item = got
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

    def close(self, timeout_s: float = 60.0) -> None:
        """Log what is queued and the final map, then flush and end the recording."""
        self.queue.close()
        self._thread.join(timeout_s)
        try:
            self.sink.log_map(force=True)
        except Exception:
            log.exception("viewer: logging the final map failed")
        d = self.queue.dropped
        if d:
            log.info("viewer: dropped %d frame and %d map items of %d / %d (it fell behind the run)",
                     d[FRAME], d[MAP], self.queue.put_count[FRAME], self.queue.put_count[MAP])
        self.rec.flush()
        self.rec.disconnect()
