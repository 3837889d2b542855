"""Record what runs publish into the store: poses, tracker status, keyframes and map updates.

The mapper service hosts one (it is the store's single writer). Subscriber callbacks only decode
and enqueue; one writer thread applies records in arrival order, so SQLite sees one writer and a
stop can flush what was received. A message that does not decode is logged, counted by stream and
error code, and dropped; the recorder goes on.
"""

from __future__ import annotations

import logging
import queue
import threading
from collections import Counter

import numpy as np

from hetslam.store import SqliteStore
from hetslam.transport import codec, keys
from hetslam.transport import slam_messages as sm
from hetslam.transport.errors import BadKeyError, WireError
from hetslam.transport.proto_gen import slam_pb2

log = logging.getLogger("hetslam.services.recorder")
_STOP = object()


STREAMS = ("poses", "status", "keyframes", "map")


class RunRecorder:
    def __init__(self, session, store: SqliteStore, run: str = "*", streams: tuple[str, ...] = STREAMS):
        """run: one run's name, or "*" for every run. streams: which of STREAMS to subscribe to; a
        host that receives the others itself (the mapper service) hands them in through record()."""
        self.store = store
        self.received: Counter = Counter()  # stream -> messages applied
        self.rejected: Counter = Counter()  # (stream, code) -> messages dropped
        self.map_gaps = 0  # map updates whose seq skipped numbers (an update was lost upstream)
        self._last_seq: dict[str, int] = {}
        self._queue: queue.Queue = queue.Queue()
        self._writer = threading.Thread(target=self._write_loop, name="recorder-writer", daemon=True)
        self._writer.start()
        pattern = "*" if run == "*" else keys.check_segment("run", run)
        unknown = [x for x in streams if x not in STREAMS]
        if unknown:
            raise ValueError(f"streams {unknown} are not among {STREAMS}")
        self._subs = [
            session.declare_subscriber(f"{keys.ROOT}/run/{pattern}/{stream}", self._callback(stream))
            for stream in streams
        ]

    def record(self, stream: str, run: str, item, culled: dict | None = None) -> None:
        """Enqueue an already decoded item (a PoseRecord, RunStatus or map message) in arrival order.
        culled {kf: (parent, T_cp)} goes with a MapUpdate: the removed keyframes' place."""
        self._queue.put((stream, run, item if culled is None else (item, culled)))

    def _callback(self, stream: str):
        types = {"poses": (slam_pb2.Pose,), "status": (slam_pb2.TrackerStatus,), "map": (slam_pb2.MapUpdate,),
                 "keyframes": sm.KEYFRAME_STREAM_TYPES}[stream]  # fmt: skip

        def on_sample(sample) -> None:
            try:
                run, _ = keys.parse_run_key(sample.key_expr)
                msg = codec.decode_one_of(sample.payload, sample.encoding, types)
                if msg.run != run:
                    raise WireError(f"message names run {msg.run!r} but came on {sample.key_expr}")
                item = self._convert(stream, msg)
            except (WireError, BadKeyError) as exc:
                self.rejected[(stream, exc.code)] += 1
                log.warning("dropped a %s message on %s: %s", stream, sample.key_expr, exc)
                return
            self._queue.put((stream, run, item))

        return on_sample

    @staticmethod
    def _convert(stream: str, msg):
        if stream == "poses":
            return sm.pose_from_proto(msg)[1]
        if stream == "status":
            return sm.status_from_proto(msg)
        return sm.map_message_from_proto(msg)

    def _write_loop(self) -> None:
        while True:
            item = self._queue.get()
            try:
                if item is _STOP:
                    return
                stream, run, value = item
                try:
                    self._apply(stream, run, value)
                    self.received[stream] += 1
                except Exception as exc:  # a bad record must not stop the recorder
                    self.rejected[(stream, "STORE")] += 1
                    log.exception("store write of a %s message of run %s failed: %s", stream, run, exc)
            finally:
                self._queue.task_done()

    def _apply(self, stream: str, run: str, value) -> None:
        from hetslam.map.messages import InitialMap, MapUpdate, NewKeyFrame, ResetMap

        s = self.store
        if stream == "poses":
            s.put_pose(run, value)
        elif stream == "status":
            s.put_status(value)
        elif isinstance(value, NewKeyFrame):
            s.put_keyframes(run, sm.keyframe_records([value.keyframe]))
        elif isinstance(value, InitialMap):
            s.put_keyframes(run, sm.keyframe_records(value.keyframes))
            s.put_map_points(run, [p.id for p in value.points], np.array([p.pos for p in value.points]).reshape(-1, 3))
        elif isinstance(value, ResetMap):
            s.reset_map(run)
            self._last_seq.pop(run, None)
        elif isinstance(value, tuple) or isinstance(value, MapUpdate):
            value, culled = value if isinstance(value, tuple) else (value, None)
            last = self._last_seq.get(run, s.map_seq(run))
            if value.seq > last + 1 and last:
                self.map_gaps += 1
                log.warning("run %s: map update %d follows %d (updates lost upstream)", run, value.seq, last)
            applied = s.apply_map_update(
                run, value.seq, sm.keyframe_records(value.keyframes), [p.id for p in value.points],
                np.array([p.pos for p in value.points]).reshape(-1, 3),
                removed_points=list(value.removed_points) + list(value.replaced_points),
                removed_keyframes=value.removed_keyframes, culled=culled,
            )  # fmt: skip
            if applied:
                self._last_seq[run] = value.seq

    def flush(self, timeout_s: float | None = None) -> None:
        """Wait until everything received so far is in the store."""
        self._queue.join() if timeout_s is None else _join_with_timeout(self._queue, timeout_s)

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self._queue.put(_STOP)
        self._writer.join(10)


def _join_with_timeout(q: queue.Queue, timeout_s: float) -> None:
    with q.all_tasks_done:
        q.all_tasks_done.wait_for(lambda: q.unfinished_tasks == 0, timeout_s)
