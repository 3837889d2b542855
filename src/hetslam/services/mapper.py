"""The mapper service: keyframes of any run in, map updates out, one LocalMapper (with its loop
closer) per run, and the durable record of every run (SQLite) — the store's single writer.

    python services/mapper/mapper.py --config services/mapper/config.yaml
    python -m hetslam.services.mapper --connect tcp/127.0.0.1:7447 --db runs.db

Wiring (docs/architecture.md "services"), the mapper half of hetslam.system.slam.SlamSystem:
- one subscriber on hetslam/run/*/keyframes; its callback decodes once and hands the message, in
  arrival order, to the recorder (keyframes and initial points reach the store) and to the run's
  queue; one thread per run feeds its LocalMapper and steps it (the core has no threads);
- each MapUpdate is published on hetslam/run/<run>/map (its processed_keyframe is the tracker's
  "mapper idle" signal) and recorded together with the culled keyframes' poses relative to their
  parents, so the store can place every frame on its keyframe's latest pose;
- wire sequence numbers continue per run from what the store holds, so a restarted mapper's
  updates are not mistaken for duplicates;
- a RunRecorder on poses and status writes the tracker's per-frame records;
- a NewKeyframe for a run whose map this process does not hold (it restarted) is answered with a
  MapUpdate carrying map_missing, and the tracker sends its map again as an InitialMap;
- at start, the runs of the store updated in the last RECOVER_WINDOW_S get one such map_missing
  update at once (seq 0, not recorded): a tracker that holds the run sends its map, forgets the
  keyframes it was waiting on (the dead mapper's queue is gone) and publishes its recent poses
  again (the dead mapper's recorder may not have committed them); the store has no descriptors or
  observations, so the map itself comes from the tracker's replica (docs/deploy.md, "Supervision");
- a queryable on hetslam/run/*/snapshot answers a run's whole map as one MapUpdate (every
  keyframe with its descriptors and associations, every point; seq = the run's current one): a
  restarted tracker resumes the run from it;
- loop closing (on by default, as `hetslam run`): each run's LocalMapper hands every keyframe it
  processed to the run's loop-closing thread (hetslam.system.loop_thread, ORB-SLAM2 LoopClosing, as
  in the in-process concurrent modes) and goes on; a correction pauses the run's local mapping
  between two keyframes, and the global BA runs in a thread of its own and merges its result with
  local mapping paused again. A closed loop's corrected keyframe poses, points and fused points go
  out as one more MapUpdate (processed_keyframe -1), which the tracker applies to its replica like
  any other. "Mapper idle" (processed_keyframe) means local mapping is done with every keyframe
  sent, as ORB-SLAM2's AcceptKeyFrames. Each loop is logged ("loop closed") and recorded in the
  store (SqliteStore.loops); the vocabulary is loaded once per process.
Bad messages are logged, counted by (stream, code) and dropped (the recorder counts its own).
"""

from __future__ import annotations

import argparse
import logging
import os
import queue
import socket
import sys
import threading
import time
from collections import Counter
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from hetslam.map.messages import InitialMap, MapUpdate, NewKeyFrame, ResetMap
from hetslam.system.components import DEFAULTS, SlamComponents, SlamOptions
from hetslam.transport import codec, keys
from hetslam.transport import slam_messages as sm
from hetslam.transport.errors import BadKeyError, MalformedMessageError, WireError
from hetslam.services.health import HealthQueryable
from hetslam.services.logs import log_event
from hetslam.services.publish import put_result, router_message_limit
from hetslam.transport.proto_gen import slam_pb2
from hetslam.transport.session import DEFAULT_ROUTER

ENV_PREFIX = "HETSLAM_MAPPER_"
# a little longer than the tracker's (600 s): the tracker closes an idle run first, so no keyframe
# of it comes after the mapper let its map go (one that does gets the map asked for again)
DEFAULT_RUN_IDLE_TIMEOUT_S = 900.0
RECOVER_WINDOW_S = 3600.0  # runs of the store updated this recently are asked for at start
_STOP = object()


def _plain(v):
    """A loop record's field as JSON (numpy scalars and tuples of them)."""
    if isinstance(v, (tuple, list)):
        return [_plain(x) for x in v]
    return v.item() if isinstance(v, np.generic) else v


class MapperServiceConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    service_id: str = Field("", description="key segment naming this process; default mapper-<host>-<pid>")
    mode: Literal["client", "peer"] = "client"
    connect: list[str] = Field(default_factory=lambda: [DEFAULT_ROUTER])
    listen: list[str] = Field(default_factory=list)
    secrets: str | None = Field(None, description="a secure topology's certificates folder (default $HETSLAM_SECRETS): join as this role over mutual TLS")
    db: str = Field("hetslam-runs.db", description="SQLite store of every run (this process is its writer)")
    settings: str = Field("KITTI04-12", description="ORB-SLAM2 settings YAML or shipped name, for every run")
    local_ba: bool = Field(DEFAULTS.local_ba, description="local bundle adjustment after each keyframe")
    ba_solver: Literal["gtsam", "schur"] = Field(DEFAULTS.ba_solver, description="the local BA's Levenberg-Marquardt "
                                                 "(optimize/bundle.py), as `hetslam run --ba-solver`")
    loop_closing: bool = Field(DEFAULTS.loop_closing, description="detect and close loops after each keyframe (as `hetslam run`)")
    vocabulary: str = Field("", description="ORB vocabulary (.hsv) for loop detection; empty: the shipped one")
    run_idle_timeout_s: float = Field(DEFAULT_RUN_IDLE_TIMEOUT_S, gt=0,
                                      description="a run without a keyframes message for this long is closed: its map, "
                                                  "threads and memory freed (the run stays in the store)")
    ros2: bool = Field(False, description="also publish each run's map points as a ROS 2 PointCloud2 (CDR) on the key "
                                          "zenoh-bridge-ros2dds maps to /hetslam/<run>/map_points (docs/ros.md; "
                                          "needs the ros extra)")
    log_level: str = "INFO"


class RunMapper:
    """One run: its LocalMapper (created by the run's InitialMap), its queue and thread."""

    def __init__(self, service: "MapperService", run: str):
        self.service = service
        self.run = run
        self.mapper = None  # LocalMapper once an InitialMap arrived
        self.loop_thread = None  # its LoopClosingThread (loop closing on)
        self.stop_switch = None  # LocalMappingStop between this run's local mapping and loop closing
        self.queue: queue.Queue = queue.Queue()
        # set when a keyframe arrives: a running local BA stops (ORB-SLAM2 InsertKeyFrame / mbAbortBA)
        self.abort_ba = threading.Event()
        self.seq = service.store.map_seq(run)  # wire seq continues from the store's
        self.processed = 0
        self.map_missing_sent = 0
        self.loop_unchecked = 0  # keyframes culled by local mapping before loop detection saw them
        self._publish_lock = threading.Lock()  # local mapping and loop closing both publish
        self._map_key = keys.map_updates(run)
        self.last_message_at = time.monotonic()  # set by the service under its lock, with each queued message
        self.closed = False
        self.ros2 = None
        if service.config.ros2:
            from hetslam.services.ros2_topics import Ros2MapPublisher

            self.ros2 = Ros2MapPublisher(service.session, run)
        self._thread = threading.Thread(target=self._loop, name=f"map-{run}", daemon=True)
        self._thread.start()

    def idle(self, now: float) -> bool:
        """Nothing queued, nothing for loop closing, and no keyframes message for run_idle_timeout_s."""
        lt = self.loop_thread
        return (now - self.last_message_at >= self.service.config.run_idle_timeout_s and self.queue.empty()
                and (lt is None or lt.pending == 0))  # fmt: skip

    def _new_mapper(self, width: int, height: int):
        from hetslam.system.loop_thread import LocalMappingStop, LoopClosingThread

        self._end_loop_thread()
        s = self.service.settings
        if width > 0 and height > 0:
            s = s.with_image_size(width, height)
        mapper = self.service.components.local_mapper(s, self._emit, run=self.run)
        mapper.abort_ba = self.abort_ba
        mapper.early_update = True  # new points reach the trackers before the local BA, as in-process
        if mapper.loop_closer is not None:
            self.stop_switch = LocalMappingStop()
            self.loop_thread = LoopClosingThread(mapper, self.stop_switch, on_loop=self._record_loop,
                                                 name=f"loop-{self.run}")
        return mapper

    def _end_loop_thread(self) -> None:
        if self.loop_thread is not None:
            self.loop_thread.reset()
            self.stop_switch.set_finished()  # nothing waits for this run's local mapping any more
            self.loop_thread.close(30)
            self.loop_thread = None

    def _emit(self, upd: MapUpdate) -> None:
        """LocalMapper's emit (local mapping and loop-closing threads; called with the map held, so
        updates are published in the order of their changes)."""
        self._publish(upd)

    def _step(self) -> bool:
        """One keyframe through local mapping (loop closing takes it from there in its thread)."""
        lt = self.loop_thread
        handed = lt.inserted if lt is not None else 0
        stepped = self.mapper.step()
        if stepped and lt is not None and lt.inserted == handed:
            self.loop_unchecked += 1  # culled before it could be handed over
        return stepped

    def _record_loop(self, loop, timing: dict) -> None:
        """A closed loop (in the loop-closing thread): logged and recorded in the store."""
        import dataclasses

        from hetslam.store.records import LoopRecord

        detail = {k: _plain(v) for k, v in dataclasses.asdict(loop).items()} | {"timings_ms": dict(timing)}
        log_event(self.service.log, "loop closed", run=self.run, **detail)
        self.service.store.put_loop(self.run, LoopRecord(loop.kf, loop.loop_kf, loop.frame_index, loop.loop_frame_index,
                                                         loop.matches, float(loop.scale), detail))  # fmt: skip

    def _publish(self, upd: MapUpdate, map_missing: bool = False) -> None:
        """Renumber, publish to the tracker, record with the culled keyframes."""
        with self._publish_lock:
            self._publish_locked(upd, map_missing)

    def _publish_locked(self, upd: MapUpdate, map_missing: bool) -> None:
        self.seq += 1
        upd.seq = self.seq
        wire = sm.map_message_to_proto(upd)
        wire.map_missing = map_missing
        self.service.put(self._map_key, wire)
        if map_missing:
            return
        rel = self.mapper.map.culled_rel
        culled = {int(k): (int(rel[k][0]), np.asarray(rel[k][1])) for k in upd.removed_keyframes if k in rel}
        self.service.recorder.record("map", self.run, upd, culled=culled)
        if self.ros2 is not None:
            self.ros2.publish(self.mapper.map)  # emit holds the map: the cloud is this update's state

    def _loop(self) -> None:
        while True:
            if self.stop_switch is not None:
                self.stop_switch.pause_if_requested()  # a loop correction / global BA merge
            try:
                item = self.queue.get(timeout=0.005)
            except queue.Empty:
                if self.service.close_if_idle(self):
                    self._end_loop_thread()
                    self.mapper = self.stop_switch = self.ros2 = None  # the map and its loop closer go
                    return
                continue
            if item is _STOP:
                self._end_loop_thread()
                return
            try:
                self._handle(*item)
            except Exception as exc:  # one bad keyframe must not end the run's mapping
                self.service.rejected[("keyframes", "MAPPING_FAILED")] += 1
                log_event(self.service.log, "mapping a message failed", logging.ERROR, run=self.run, error=repr(exc))

    def _handle(self, msg, size: tuple[int, int]) -> None:
        if isinstance(msg, InitialMap):
            self.mapper = self._new_mapper(*size)
            self.mapper.receive(msg)
            log_event(self.service.log, "initial map", run=self.run, keyframes=len(msg.keyframes), points=len(msg.points))
        elif isinstance(msg, ResetMap):
            if self.mapper is not None:
                if self.loop_thread is not None:
                    self.loop_thread.reset()
                self.mapper.receive(msg)
        elif isinstance(msg, NewKeyFrame):
            if self.mapper is None or self.mapper.first_kf < 0:
                self.map_missing_sent += 1
                log_event(self.service.log, "keyframe for a run without a map here: asking the tracker for it",
                          logging.WARNING, run=self.run, keyframe=msg.keyframe.id)  # fmt: skip
                self._publish(MapUpdate(self.run, 0, processed_keyframe=int(msg.keyframe.id)), map_missing=True)
                return
            self.mapper.receive(msg)
            while self._step():  # one MapUpdate per keyframe (loop closing sends its own)
                self.processed += 1
                if self.stop_switch is not None:
                    self.stop_switch.pause_if_requested()

    def snapshot(self) -> MapUpdate | None:
        """The whole map as one MapUpdate (taken with the map held), None when there is none."""
        m = self.mapper
        if m is None or m.first_kf < 0:
            return None
        with m.map_lock:
            the_map = m.map
            return MapUpdate(self.run, self.seq, keyframes=[the_map.keyframe_state(k) for k in sorted(the_map.keyframes)],
                             points=[the_map.point_state(p) for p in sorted(the_map.points)])  # fmt: skip

    def loop_closing_stats(self) -> dict:
        lc = self.mapper.loop_closer if self.mapper is not None else None
        if lc is None:
            return {"enabled": self.service.vocabulary is not None}
        timings = list(lc.timings)
        detect = [t.get("candidate_detection", 0.0) for t in timings]
        lt = self.loop_thread
        unchecked = self.loop_unchecked + (lt.skipped if lt is not None else 0)
        return {"enabled": True, "keyframes_checked": len(timings), "keyframes_unchecked": unchecked,
                "pending": lt.pending if lt is not None else 0, "error": lt.error if lt is not None else None,
                "loops": len(lc.loops), "loop_keyframes": [[lp.kf, lp.loop_kf] for lp in lc.loops],
                "candidate_detection_ms_mean": float(np.mean(detect)) if detect else 0.0,
                "loop_closing_ms_total": float(sum(t.get("loop_closing_total", 0.0) for t in timings))}  # fmt: skip

    def describe(self) -> dict:
        # queued: keyframes (and other messages) still to map, plus those loop closing has not checked
        lt = self.loop_thread
        queued = self.queue.qsize() + (lt.pending if lt is not None else 0)
        return {"has_map": self.mapper is not None and self.mapper.first_kf >= 0, "queued": queued,
                "processed_keyframes": self.processed, "map_seq": self.seq, "map_missing_sent": self.map_missing_sent,
                "keyframes": len(self.mapper.map.keyframes) if self.mapper else 0,
                "map_points": len(self.mapper.map.points) if self.mapper else 0,
                "loop_closing": self.loop_closing_stats()}  # fmt: skip

    def stop(self, timeout_s: float) -> None:
        self.queue.put(_STOP)
        self._thread.join(timeout_s)


class MapperService:
    def __init__(self, config: MapperServiceConfig, session, log: logging.Logger):
        import hetslam.mapping.local_mapper  # noqa: F401  imported now, not in a Zenoh callback's run start
        import hetslam.loop.loop_closer  # noqa: F401
        from hetslam.io import find_settings, load_settings
        from hetslam.store import SqliteStore
        from hetslam.services.recorder import RunRecorder

        self.config = config
        self.session = session
        self.log = log
        self.service_id = config.service_id or f"mapper-{socket.gethostname()}-{os.getpid()}"
        keys.check_segment("service id", self.service_id)
        self.settings = load_settings(find_settings(config.settings))  # a file path as is, or a shipped name
        if config.ros2:
            from hetslam.ros.extra import require_ros_extra

            require_ros_extra("the mapper's ros2 setting")  # at start, not in the first run's thread
        # the same components as an in-process run (system/components.py); the vocabulary once per
        # process: every run's LoopCloser shares it (read-only)
        self.components = SlamComponents(SlamOptions(loop_closing=config.loop_closing, local_ba=config.local_ba,
                                                     relocalization=False, vocabulary=config.vocabulary or None,
                                                     ba_solver=config.ba_solver))
        self.vocabulary = self.components.vocabulary
        self.store = SqliteStore(config.db)
        self.recorder = RunRecorder(session, self.store, streams=("poses", "status"))
        self.rejected: Counter = Counter()
        self.runs: dict[str, RunMapper] = {}
        self.runs_closed_idle = 0
        self._lock = threading.Lock()
        self._put_lock = threading.Lock()
        self._sub = None
        self._snapshots = None
        self._health: HealthQueryable | None = None

    def start(self) -> None:
        self._sub = self.session.declare_subscriber(keys.all_runs("keyframes"), self._on_keyframes)
        self._snapshots = self.session.declare_queryable(keys.all_runs("snapshot"), self._on_snapshot)
        self._health = HealthQueryable(self.session, "mapper", self.service_id, self.describe)
        self._ask_for_recent_maps()
        log_event(self.log, "ready", service_id=self.service_id, db=self.config.db, settings=str(self.settings.path),
                  loop_closing=self.config.loop_closing, vocabulary=self.config.vocabulary or "shipped")  # fmt: skip

    def _ask_for_recent_maps(self) -> None:
        """A restarted mapper recovers its runs: the store names them, their trackers hold the maps."""
        import time

        now = time.time()
        runs = [r.run for r in self.store.list_runs() if now - r.updated_at <= RECOVER_WINDOW_S]
        for run in runs:
            wire = sm.map_message_to_proto(MapUpdate(run, 0))
            wire.map_missing = True
            self.put(keys.map_updates(run), wire)
        if runs:
            log_event(self.log, "asked trackers for the maps of the store's recent runs", runs=len(runs),
                      window_s=RECOVER_WINDOW_S)  # fmt: skip

    def put(self, key: str, msg) -> None:
        put_result(self.session, self._put_lock, key, msg, self.log)

    def _on_keyframes(self, sample) -> None:
        try:
            run, _ = keys.parse_run_key(sample.key_expr)
            msg = codec.decode_one_of(sample.payload, sample.encoding, sm.KEYFRAME_STREAM_TYPES)
            if msg.run != run:
                raise MalformedMessageError(f"{type(msg).__name__} names run {msg.run!r} but came on {sample.key_expr}")
            item = sm.map_message_from_proto(msg)
        except (WireError, BadKeyError) as exc:
            code = getattr(exc, "code", "MALFORMED")
            self.rejected[("keyframes", code)] += 1
            log_event(self.log, "dropped a keyframes message", logging.WARNING, key=str(sample.key_expr), code=code, error=str(exc))
            return
        size = (int(msg.image_width), int(msg.image_height)) if isinstance(msg, slam_pb2.InitialMap) else (0, 0)
        with self._lock:  # queued under the lock: a run closing for idleness (close_if_idle) loses nothing
            rm = self.runs.get(run)
            if rm is None:
                rm = self.runs[run] = RunMapper(self, run)
            rm.last_message_at = time.monotonic()
            rm.queue.put((item, size))
        self.recorder.record("keyframes", run, item)
        if isinstance(item, NewKeyFrame):
            rm.abort_ba.set()

    def close_if_idle(self, rm: RunMapper) -> bool:
        """Called by a run's thread with its queue empty: close the run (True) if it has been idle for
        run_idle_timeout_s. A later keyframe of it makes a new RunMapper, which asks the tracker for
        the map (map_missing), as after a restart."""
        if not rm.idle(time.monotonic()):
            return False
        with self._lock:
            if not rm.idle(time.monotonic()) or self.runs.get(rm.run) is not rm:
                return False
            del self.runs[rm.run]
            rm.closed = True
            self.runs_closed_idle += 1
        log_event(self.log, "run closed: idle", run=rm.run, idle_s=self.config.run_idle_timeout_s,
                  keyframes=len(rm.mapper.map.keyframes) if rm.mapper is not None else 0)  # fmt: skip
        return True

    def _on_snapshot(self, query) -> None:
        """A run's whole map for a restarted tracker; an error reply naming why when there is none."""
        try:
            run, _ = keys.parse_run_key(query.key_expr)
            rm = self.runs.get(run)
            snap = rm.snapshot() if rm is not None else None
            if snap is None:
                query.reply_err(f"mapper {self.service_id} holds no map of run {run}".encode())
                return
            payload, encoding = codec.encode(sm.map_message_to_proto(snap))
            if len(payload) > router_message_limit():
                log_event(self.log, "map snapshot larger than the router's max_message_bytes: a router with that "
                          "limit drops the reply", logging.ERROR, run=run, bytes=len(payload), limit=router_message_limit())
            query.reply(query.key_expr, payload, encoding=encoding)
            log_event(self.log, "map snapshot sent", run=run, keyframes=len(snap.keyframes), points=len(snap.points),
                      bytes=len(payload))  # fmt: skip
        except Exception as exc:  # a bad query must not end the queryable
            log_event(self.log, "map snapshot failed", logging.WARNING, key=str(query.key_expr), error=repr(exc))
            query.reply_err(f"snapshot failed: {exc}".encode())
        finally:
            query.drop()

    def describe(self) -> dict:
        rec = self.recorder
        rejected = Counter({f"{s}/{c}": n for (s, c), n in self.rejected.items()})
        rejected.update({f"{s}/{c}": n for (s, c), n in rec.rejected.items()})
        return {"runs": {r: rm.describe() for r, rm in list(self.runs.items())}, "rejected": dict(rejected),
                "runs_closed_idle": self.runs_closed_idle,
                "run_threads": sum(t.name.startswith("map-") for t in threading.enumerate()),  # one per live run
                "recorded": dict(rec.received), "map_gaps": rec.map_gaps, "db": self.config.db}  # fmt: skip

    def stop(self, reason: str = "exit") -> None:
        log_event(self.log, "stopping", reason=reason)
        if self._sub is not None:
            self._sub.undeclare()
        if self._snapshots is not None:
            self._snapshots.undeclare()
        for rm in list(self.runs.values()):
            rm.stop(30)
        self.recorder.flush(10)
        self.recorder.close()
        if self._health is not None:
            self._health.close()
        self.store.close()
        log_event(self.log, "stopped", runs=sorted(self.runs))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hetslam-mapper", description=__doc__.splitlines()[0])
    p.add_argument("--config", help="YAML (overridden by HETSLAM_MAPPER_* env, overridden by flags)")
    p.add_argument("--service-id")
    p.add_argument("--mode", choices=["client", "peer"])
    p.add_argument("--connect", action="append")
    p.add_argument("--listen", action="append")
    p.add_argument("--db")
    p.add_argument("--settings")
    p.add_argument("--no-local-ba", dest="local_ba", action="store_const", const=False)
    p.add_argument("--ba-solver", choices=["gtsam", "schur"], help="the local BA's LM (default: hetslam run's)")
    p.add_argument("--loop-closing", dest="loop_closing", action="store_const", const=True)
    p.add_argument("--no-loop-closing", dest="loop_closing", action="store_const", const=False,
                   help="do not detect and close loops")
    p.add_argument("--vocabulary", help="ORB vocabulary file (.hsv) for loop detection (default: the shipped one)")
    p.add_argument("--run-idle-timeout-s", type=float,
                   help=f"close a run without a keyframe for this long (default {DEFAULT_RUN_IDLE_TIMEOUT_S:g} s)")
    p.add_argument("--ros2", dest="ros2", action="store_const", const=True,
                   help="also publish map points as a ROS 2 PointCloud2 for zenoh-bridge-ros2dds (docs/ros.md)")
    p.add_argument("--log-level")
    return p


def main(argv: list[str] | None = None) -> int:
    from hetslam.services.process import run_service_process

    return run_service_process("mapper", build_parser(), MapperServiceConfig, ENV_PREFIX, MapperService, argv)


if __name__ == "__main__":
    sys.exit(main())
