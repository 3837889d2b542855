"""Watch a run of a running services topology: subscribe to its poses, keyframes, map updates and
(optionally) frames on Zenoh (transport/keys.py) and log them to rerun.

Subscriber callbacks only decode and queue (a DropQueue: frames first when the viewer falls behind);
one thread logs. Loops are not published on a key (the mapper writes them to the store), so they are
shown only when a store is given (`--db`): it is read for new loops once a second."""

from __future__ import annotations

import logging
import threading
import time

from hetslam.viewer.drop_queue import FRAME, MAP, DropQueue
from hetslam.viewer.model import stored_loop
from hetslam.viewer.rerun_log import RerunSink, encode_jpeg, set_frame_time

log = logging.getLogger("hetslam.viewer.attach")


class ZenohAttachment:
    def __init__(self, session, run: str, sink: RerunSink, images: bool = True, store_path=None,
                 capacity: int = 64) -> None:
        """store_path: the services' store, read for the run's loops (opened once it exists: the viewer
        may start before the mapper made it)."""
        from hetslam.transport import codec, keys
        from hetslam.transport import slam_messages as sm
        from hetslam.transport.proto_gen import frames_pb2, slam_pb2

        self.run, self.sink, self.store_path, self.store = run, sink, store_path, None
        self.queue = DropQueue(capacity)
        self.rejected = 0
        self.received = {"poses": 0, "keyframes": 0, "map": 0, "frames": 0}
        self._codec, self._sm = codec, sm
        self._loops_seen = 0
        self._stop = threading.Event()
        sink.start(run, None)
        streams = {"poses": (slam_pb2.Pose,), "keyframes": sm.KEYFRAME_STREAM_TYPES, "map": (slam_pb2.MapUpdate,)}
        if images:
            streams["frames"] = (frames_pb2.Frame,)
        self._subs = [session.declare_subscriber(keys.run_key(run, s), self._callback(s, types))
                      for s, types in streams.items()]
        self._thread = threading.Thread(target=self._log_loop, name="hetslam-viewer-attach", daemon=True)
        self._thread.start()

    def _callback(self, stream: str, types):
        sm = self._sm

        def on_sample(sample) -> None:
            try:
                msg = self._codec.decode_one_of(sample.payload, sample.encoding, types)
                if stream == "poses":
                    item = ("pose", sm.pose_from_proto(msg)[1])
                elif stream == "frames":
                    item = ("frame", sm.frame_from_proto(msg))
                else:
                    item = ("map", sm.map_message_from_proto(msg))
            except Exception as exc:  # a message that does not decode is counted and skipped
                self.rejected += 1
                log.warning("viewer: dropped a %s message: %s", stream, exc)
                return
            self.received[stream] += 1
            self.queue.put(FRAME if stream in ("poses", "frames") else MAP, item)

        return on_sample

    def _log_loop(self) -> None:
        next_loop_check = 0.0
        while not self._stop.is_set() or len(self.queue):
            got = self.queue.get(timeout_s=0.2)
            if self.store_path is not None and time.monotonic() >= next_loop_check:
                next_loop_check = time.monotonic() + 1.0
                self._new_loops()
            if got is None:
                continue
            _, (what, item) = got
            try:
                if what == "pose":
                    self.sink.pose(item.frame_index, item.timestamp, item.state, item.reason, item.T_wc,
                                   item.keyframe_id)
                elif what == "frame":
                    set_frame_time(self.sink.rec, item.index, item.timestamp)
                    jpg = encode_jpeg(item.image)
                    if jpg is not None:
                        self.sink.rec.log("world/camera/image",
                                          self.sink.rr.EncodedImage(contents=jpg, media_type="image/jpeg"))
                else:
                    self.sink.map_message(item)
            except Exception:
                log.exception("viewer: logging a %s failed", what)

    def _new_loops(self) -> None:
        from pathlib import Path

        from hetslam.store import SqliteStore

        try:
            if self.store is None:
                if not Path(self.store_path).is_file():
                    return
                self.store = SqliteStore(self.store_path, readonly=True)
            loops = self.store.loops(self.run)
        except Exception as exc:
            log.warning("viewer: reading loops from the store failed: %s", exc)
            return
        for lp in loops[self._loops_seen:]:
            self.sink.map_message(stored_loop(lp))
        self._loops_seen = len(loops)

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self.queue.close()
        self._stop.set()
        self._thread.join(30)
        self.sink.log_map(force=True)

