"""The tracker service: frames of any run in, poses, status and keyframes out, one Tracker per run.

    python services/tracker/tracker.py --config services/tracker/config.yaml
    python -m hetslam.services.tracker --connect tcp/127.0.0.1:7447 --settings KITTI04-12

Wiring (docs/protocol.md, docs/architecture.md "services"), the distributed form of
hetslam.system.slam.SlamSystem:
- one subscriber on hetslam/run/*/frames; its callback only decodes and puts the frame into its
  run's ring of `ring_size` (1: the freshest frame wins over a backlog); a frame a newer
  one replaced before it was tracked is counted as dropped and reported in the status;
- one thread per run owns that run's Tracker (the core has no threads of its own);
- the initializer's RANSAC jobs go to the accelerator worker pool (WorkerPool.run_job);
- per frame a Pose (T_wc, or the state and why not, and ref_kf + T_cr so the store can place the
  frame on its keyframe's latest pose) and a TrackerStatus; keyframe messages to the mapper;
- hetslam/run/*/map: the mapper's updates; an update's processed_keyframe tells this service that
  the mapper is done with that keyframe. With wait_for_mapper (SlamSystem's offline mode) a needed
  keyframe waits until every keyframe sent is processed, at most mapper_wait_s (a dead mapper must
  not stop tracking); without it (realtime) a keyframe goes to a busy mapper only while tracking is
  weak and fewer than 3 are pending (the in-process rule; the InterruptBA signal does not cross to the
  mapper service yet).
- a MapUpdate with map_missing (the mapper restarted and lost its map) makes the run send its
  whole map again as an InitialMap, forget the keyframes it waited on (the dead mapper's queue is
  gone), and publish its last REPUBLISH_POSES pose records again (same records: the store's rows
  stay as they were; those the dead mapper had not committed arrive now).
- a restarted tracker (this process is new) that gets frames of a run the mapper holds a map of
  resumes it from the mapper's map: it asks the mapper's snapshot queryable for the whole map,
  makes it its replica (Tracker.adopt_map: new ids continue past the map's) and starts LOST, so
  the next frames relocalize on it and tracking goes on. If the snapshot cannot be had (no answer
  within SNAPSHOT_TIMEOUT_S, an error reply), every frame of that run is recorded DROPPED with the
  reason: none is lost silently.
- relocalization (on by default, as `hetslam run`): a LOST run relocalizes against its replica of
  the map (ORB-SLAM2 Tracking::Relocalization, hetslam.tracking.relocalization); the replica's
  keyframes arrive with their descriptors (the tracker's own, and every MapUpdate), so each run's
  Relocalizer builds its keyframe database from them; the vocabulary is loaded once per process.
  Loop corrections of the mapper reach the replica as ordinary MapUpdates.
Bad messages on either key are logged, counted by (stream, code) and dropped.

Bounds (docs/deploy.md "Limits"): a frame message over max_frame_bytes, or whose image header says
more than max_frame_pixels, is refused before it is parsed or decoded (code TOO_LARGE); at most
max_runs runs are live at once (a frame of one more run is refused, TOO_MANY_RUNS, and the run is
listed in the health's refused_runs so `hetslam feed` can say why); a run that gets no frame for
run_idle_timeout_s is closed: its thread ends and its tracker and map replica are freed (its records
stay in the store), and later frames of it are refused (RUN_CLOSED). Each refusal is one log line
and a count in `rejected` (the health query).
"""

from __future__ import annotations

import argparse
import collections
import itertools
import logging
import os
import socket
import sys
import threading
import time
import weakref
from collections import Counter
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from hetslam.map.messages import InitialMap, MapUpdate, NewKeyFrame, ResetMap
from hetslam.store.records import PoseRecord, RunStatus
from hetslam.system.components import DEFAULTS, SlamComponents, SlamOptions
from hetslam.tracking.extraction import ORB_BACKENDS, POOL
from hetslam.transport import codec, keys
from hetslam.transport import slam_messages as sm
from hetslam.io.image_limits import DEFAULT_MAX_BYTES, DEFAULT_MAX_PIXELS, ImageLimits
from hetslam.transport.errors import BadKeyError, FrameTooLargeError, MalformedMessageError, WireError
from hetslam.services.health import HealthQueryable
from hetslam.services.logs import log_event
from hetslam.services.publish import put_result
from hetslam.transport.proto_gen import frames_pb2, slam_pb2
from hetslam.transport.session import DEFAULT_ROUTER

ENV_PREFIX = "HETSLAM_TRACKER_"
REPUBLISH_POSES = 2000  # pose records a run keeps to publish again for a restarted mapper
SNAPSHOT_TIMEOUT_S = 30.0  # a restarted tracker's wait for the mapper's map of a run
DEFAULT_MAX_RUNS = 200
DEFAULT_RUN_IDLE_TIMEOUT_S = 600.0
REMEMBERED_RUNS = 10_000  # closed and refused run names kept (bounded: a name is at most a few hundred bytes)


class TrackerServiceConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    service_id: str = Field("", description="key segment naming this process; default tracker-<host>-<pid>")
    mode: Literal["client", "peer"] = "client"
    connect: list[str] = Field(default_factory=lambda: [DEFAULT_ROUTER])
    listen: list[str] = Field(default_factory=list)
    secrets: str | None = Field(None, description="a secure topology's certificates folder (default $HETSLAM_SECRETS): join as this role over mutual TLS")
    settings: str = Field("KITTI04-12", description="ORB-SLAM2 settings YAML or shipped name, for every run")
    wait_for_mapper: bool = Field(True, description="a needed keyframe waits for the mapper (offline); false: realtime")
    mapper_wait_s: float = Field(30.0, gt=0, description="longest wait for the mapper before tracking goes on")
    ring_size: int = Field(1, ge=1, description="frames kept per run while the tracker is busy; older ones are dropped")
    pool_timeout_s: float = Field(10.0, gt=0, description="per-attempt timeout of an accelerator job")
    device_type: str = Field("", description="preferred accelerator device type (cpu | gpu | fpga), empty: any")
    worker_fallback: bool = Field(True, description="run a job in-process when no worker serves it")
    relocalization: bool = Field(DEFAULTS.relocalization,
                                 description="a LOST run relocalizes on its map (as `hetslam run`); false: stays LOST")
    accel: Literal[ORB_BACKENDS + (POOL,)] = Field(
        DEFAULTS.accel, description="where ORB extraction runs: in this process (auto | numpy | opencl | cuda) or on "
                                    "the accelerator workers (pool: one job per frame, the pool's retry and fallback)")
    vocabulary: str = Field("", description="ORB vocabulary (.hsv) for relocalization; empty: the shipped one")
    ros2: bool = Field(False, description="also publish each run's pose, path and tf as ROS 2 messages (CDR) on the "
                                          "keys zenoh-bridge-ros2dds maps to /hetslam/<run>/... (docs/ros.md; "
                                          "needs the ros extra)")
    max_frame_bytes: int = Field(DEFAULT_MAX_BYTES, ge=1, description="largest frame message accepted (bytes)")
    max_frame_pixels: int = Field(DEFAULT_MAX_PIXELS, ge=1,
                                  description="largest image accepted (width x height), read from its header before decoding")
    max_runs: int = Field(DEFAULT_MAX_RUNS, ge=1, description="runs tracked at once; a frame of one more run is refused")
    run_idle_timeout_s: float = Field(DEFAULT_RUN_IDLE_TIMEOUT_S, gt=0,
                                      description="a run without a frame for this long is closed (thread and memory freed)")
    log_level: str = "INFO"


class RunRefusedError(WireError):
    """A frame of a run this tracker does not take: over max_runs, or a run closed for idleness."""

    def __init__(self, message: str, code: str):
        super().__init__(message)
        self.code = code


_LIVE_TRACKERS: "weakref.WeakSet" = weakref.WeakSet()  # every run's Tracker still in memory
_NAMES_LOCK = threading.Lock()  # the Zenoh callback threads and the runs' threads write these names


def _remember(names: collections.OrderedDict, run: str, why: str) -> None:
    with _NAMES_LOCK:
        names[run] = why
        names.move_to_end(run)
        while len(names) > REMEMBERED_RUNS:
            names.popitem(last=False)


def _newest(names: collections.OrderedDict, n: int) -> dict[str, str]:
    with _NAMES_LOCK:
        return dict(itertools.islice(reversed(names.items()), n))


class RunTracker:
    """One run: its Tracker, its frame ring and the thread that tracks."""

    def __init__(self, service: "TrackerService", run: str, settings, width: int, height: int):
        self.service = service
        self.run = run
        self.width, self.height = width, height
        self.log = service.log
        self._cond = threading.Condition()
        self._ring: collections.deque = collections.deque()
        self._updates: list = []
        self._resend_map = False
        self._republish = False
        self._recent_poses: collections.deque = collections.deque(maxlen=REPUBLISH_POSES)
        self.newest_offered = -1  # a frame index at or below it is one sent again: not tracked twice
        self.frames_again = 0
        self.orphaned: str | None = None  # None: not checked yet; "": tracked here; else why frames are dropped
        self.resumed: dict | None = None  # the map it resumed from, when a restarted tracker did
        self._resume_hook = None  # services/resume.py, until a resumed run relocalized
        self.pending_kfs: set[int] = set()  # sent to the mapper, not yet processed
        self.frames_seen = self.frames_lost = self.frames_dropped = 0
        self.last_state, self.last_reason, self.last_index, self.last_timestamp = "NOT_INITIALIZED", "", -1, 0.0
        self.mapper_waits_timed_out = 0
        self.closed = False  # set by the run's thread when it ends for idleness; offer() then refuses
        self.last_frame_at = time.monotonic()
        cfg = service.config
        # the same components as an in-process run (system/components.py); one relocalizer database
        # per run (it follows that run's replica), one vocabulary per process
        self.relocalizer = service.components.relocalizer()
        self.relocalizations = 0
        self.tracker = service.components.tracker(
            settings, self._emit, run=run, relocalizer=self.relocalizer, run_job=service.pool.run_job,
            mapper_idle=self._mapper_idle, wait_for_mapper=self._wait_mapper_idle if cfg.wait_for_mapper else None,
            mapper_backlog=self._mapper_backlog,
        )  # fmt: skip
        _LIVE_TRACKERS.add(self.tracker)  # the health's trackers_in_memory: freed ones leave it
        self._keys = {s: keys.run_key(run, s) for s in ("keyframes", "poses", "status")}
        self.ros2 = None
        if cfg.ros2:
            from hetslam.services.ros2_topics import Ros2PosePublisher

            self.ros2 = Ros2PosePublisher(service.session, run)
        self._thread = threading.Thread(target=self._loop, name=f"track-{run}", daemon=True)
        self._thread.start()

    # -- inputs (Zenoh callback threads) --------------------------------------------------------
    def offer(self, frame: sm.WireFrame) -> bool:
        """Queue a frame; False when the run has closed (idle) and takes no more frames."""
        dropped = again = None
        with self._cond:
            if self.closed:
                return False
            self.last_frame_at = time.monotonic()
            if frame.index <= self.newest_offered:
                # sent again (the feeder's frame or its pose was lost, e.g. while the router restarted):
                # its outcome, if it has one yet, is published again; the frame is not tracked twice
                self.frames_again += 1
                again = [r for r in self._recent_poses if r.frame_index == frame.index][-1:]
            else:
                self.newest_offered = frame.index
                if len(self._ring) >= self.service.config.ring_size:
                    dropped = self._ring.popleft()
                    self.frames_dropped += 1
                self._ring.append(frame)
                self._cond.notify_all()
        for rec in again or ():  # outside the lock: a put may block
            self.service.put(self._keys["poses"], sm.pose_to_proto(self.run, rec))
        if dropped is not None:  # every frame gets an outcome, also one never tracked
            self._publish_pose(PoseRecord(dropped.index, dropped.timestamp, None, "DROPPED",
                                          f"frame {frame.index} arrived before this one was tracked (ring of "
                                          f"{self.service.config.ring_size}: the freshest frames win)"))  # fmt: skip
        return True

    def on_map_update(self, upd: MapUpdate, map_missing: bool) -> None:
        with self._cond:
            self._updates.append(upd)
            self.pending_kfs.discard(int(upd.processed_keyframe))
            if map_missing:
                self._resend_map = self._republish = True
                self.pending_kfs.clear()  # a restarted mapper will never answer for these
            self._cond.notify_all()

    # -- mapper state, as the Tracker asks for it ----------------------------------------------
    def _mapper_idle(self) -> bool:
        with self._cond:
            return not self.pending_kfs

    def _mapper_backlog(self) -> int:
        with self._cond:
            return len(self.pending_kfs)

    def _wait_mapper_idle(self) -> None:
        deadline = time.monotonic() + self.service.config.mapper_wait_s
        with self._cond:
            while self.pending_kfs and not self.service.stopping.is_set():
                left = deadline - time.monotonic()
                if left <= 0:
                    self.mapper_waits_timed_out += 1
                    log_event(self.log, "mapper did not answer; tracking goes on", logging.WARNING, run=self.run,
                              pending_keyframes=sorted(self.pending_kfs), waited_s=self.service.config.mapper_wait_s)  # fmt: skip
                    self.pending_kfs.clear()  # its answers for these may never come (a restarted mapper)
                    return
                self._cond.wait(left)

    # -- outputs -------------------------------------------------------------------------------
    def _emit(self, msg) -> None:
        """The Tracker's messages to the mapper (called from inside track())."""
        if isinstance(msg, NewKeyFrame):
            with self._cond:
                self.pending_kfs.add(int(msg.keyframe.id))
        elif isinstance(msg, ResetMap):
            with self._cond:
                self.pending_kfs.clear()  # the mapper drops its queue with the map
        wire = sm.map_message_to_proto(msg)
        if isinstance(msg, InitialMap):
            wire.image_width, wire.image_height = self.width, self.height
        self.service.put(self._keys["keyframes"], wire)

    def _publish_pose(self, rec: PoseRecord) -> None:
        with self._cond:
            self._recent_poses.append(rec)
        self.service.put(self._keys["poses"], sm.pose_to_proto(self.run, rec))
        if self.ros2 is not None:
            self.ros2.publish(rec)

    def _republish_poses(self) -> None:
        with self._cond:
            recs = list(self._recent_poses)
        for rec in recs:
            self.service.put(self._keys["poses"], sm.pose_to_proto(self.run, rec))
        log_event(self.log, "published recent poses again for a restarted mapper", run=self.run, poses=len(recs))

    def status(self) -> RunStatus:
        t = self.tracker
        with self._cond:
            pending = len(self.pending_kfs)
        return RunStatus(
            run=self.run, state=self.last_state, reason=self.last_reason, frames_seen=self.frames_seen,
            frames_lost=self.frames_lost, keyframes=len(t.map.keyframes) if t is not None else 0,  # None: closed, freed
            map_points=len(t.map.points) if t is not None else 0,
            last_frame_index=self.last_index, timestamp=self.last_timestamp, frames_dropped=self.frames_dropped,
            keyframes_pending=pending,
        )  # fmt: skip

    # -- the run's thread ----------------------------------------------------------------------
    def _next_frame(self) -> sm.WireFrame | None:
        idle_s = self.service.config.run_idle_timeout_s
        with self._cond:
            # a restarted mapper is answered also when no frame comes (the run's last frames went
            # out while it was down: their poses are published again now, not at a next frame)
            while not self._ring and not self._republish and not self.service.stopping.is_set():
                if time.monotonic() - self.last_frame_at >= idle_s:
                    self.closed = True  # under the lock: an offer() after this is refused, none is lost
                    return None
                self._cond.wait(min(0.5, idle_s))
            if not self._ring and not self._republish:
                return None
            frame = self._ring.popleft() if self._ring else None
            updates, self._updates = self._updates, []
            resend, self._resend_map = self._resend_map, False
            republish, self._republish = self._republish, False
        for upd in updates:
            self.tracker.on_map_update(upd)
        if resend:
            self._resend_whole_map()
        if republish:
            self._republish_poses()
        return frame

    def _resend_whole_map(self) -> None:
        m = self.tracker.map
        if not m.keyframes:
            return
        self.tracker._apply_updates()  # the resent map includes every correction received so far
        kfs = [m.keyframe_state(k) for k in sorted(m.keyframes)]
        pts = [m.point_state(p) for p in sorted(m.points)]
        log_event(self.log, "mapper lost its map: sending ours", logging.WARNING, run=self.run, keyframes=len(kfs), points=len(pts))
        self._emit(InitialMap(self.run, kfs, pts))

    def _loop(self) -> None:
        while not self.service.stopping.is_set():
            frame = self._next_frame()
            if self.closed:
                self.service.close_idle_run(self)
                self._free()
                return
            if frame is None:
                continue
            if self.orphaned is None:
                self.orphaned = self._orphan_reason()
            try:
                if self.orphaned:
                    self._drop(frame, self.orphaned)
                else:
                    self._track(frame)
            except Exception as exc:  # one bad frame must not end the run's thread
                self.service.rejected[("frames", "TRACKING_FAILED")] += 1
                log_event(self.log, "tracking a frame failed", logging.ERROR, run=self.run, frame=frame.index, error=repr(exc))
                self._publish_pose(PoseRecord(frame.index, frame.timestamp, None, "LOST", f"tracking failed: {exc}"))

    def _orphan_reason(self) -> str:
        """"" when this process may track the run; else why not: the mapper holds a map of it that
        an earlier tracker process built (this one restarted and has no replica of it)."""
        from hetslam.services.health import query_health

        try:
            mappers = query_health(self.service.session, "mapper", timeout_s=2.0)
        except Exception as exc:  # no answer: nothing says the run is someone else's
            log_event(self.log, "mapper health query failed", logging.WARNING, run=self.run, error=repr(exc))
            return ""
        held = [h.get("id") for h in mappers if (h.get("runs") or {}).get(self.run, {}).get("has_map")]
        if not held:
            return ""
        try:
            self._resume_from_snapshot()
            return ""
        except (WireError, ValueError) as exc:
            reason = (f"tracker restarted: the mapper holds run {self.run}'s map, which this tracker process could not "
                      f"get ({exc}); frame dropped")  # fmt: skip
        log_event(self.log, "run started by an earlier tracker process: its frames are recorded DROPPED", logging.WARNING,
                  run=self.run, mappers=held, reason=reason)  # fmt: skip
        return reason

    def _resume_from_snapshot(self) -> None:
        """The mapper's whole map of this run becomes the replica; tracking starts LOST (relocalizes)."""
        from hetslam.services.resume import ResumeRelocalization, replica_from_snapshot

        replies = list(self.service.session.get(keys.map_snapshot(self.run), timeout=SNAPSHOT_TIMEOUT_S))
        ok = [r.ok for r in replies if r.ok is not None]
        if not ok:
            errs = [r.err.payload.to_string() for r in replies if r.err is not None]
            raise WireError(f"no snapshot of run {self.run} from the mapper: {'; '.join(errs) or 'no reply'}")
        upd = sm.map_message_from_proto(codec.decode(ok[0].payload, ok[0].encoding, slam_pb2.MapUpdate))
        if not isinstance(upd, MapUpdate) or not upd.keyframes:
            raise ValueError(f"the mapper's snapshot of run {self.run} holds no keyframes")
        replica = replica_from_snapshot(upd, self.tracker.pyramid, self.run)
        self.tracker.adopt_map(replica)
        if self.tracker.relocalize is not None:
            self._resume_hook = self.tracker.relocalize = ResumeRelocalization(self.tracker.relocalize)
        self.tracker.reason = "tracker restarted: resuming on the mapper's map, not relocalized yet"
        self.resumed = {"keyframes": len(replica.keyframes), "points": len(replica.points), "seq": upd.seq}
        log_event(self.log, "resumed a run from the mapper's map", run=self.run, **self.resumed)

    def _drop(self, frame: sm.WireFrame, reason: str) -> None:
        self.frames_seen += 1
        self.frames_dropped += 1
        self.last_state, self.last_reason = "DROPPED", reason
        self.last_index, self.last_timestamp = frame.index, frame.timestamp
        self._publish_pose(PoseRecord(frame.index, frame.timestamp, None, "DROPPED", reason))
        self.service.put(self._keys["status"], sm.status_to_proto(self.status()))

    def _free(self) -> None:
        """Drop the run's Tracker (its map replica, frames, relocalizer database) now: its callbacks
        refer back to this object, a cycle that would wait for the cyclic collector."""
        import gc

        self.tracker = self.relocalizer = None
        with self._cond:
            self._updates, self._ring = [], collections.deque()
        gc.collect()

    def _track(self, frame: sm.WireFrame) -> None:
        import cv2

        img = frame.image if frame.image.ndim == 2 else cv2.cvtColor(frame.image, cv2.COLOR_BGR2GRAY)
        if img.shape != (self.height, self.width):
            raise MalformedMessageError(f"frame {frame.index} is {img.shape[1]}x{img.shape[0]}, the run's camera "
                                        f"{self.width}x{self.height}")  # fmt: skip
        res = self.tracker.track(frame.index, frame.timestamp, img)
        if self._resume_hook is not None:  # a resumed run's first relocalization: its motion prior
            self._resume_hook.after_track(self.tracker)
            if self._resume_hook.done and self._resume_hook.pending is None:
                self._resume_hook = None
        if res.state.value == "OK" and self.tracker.last_init is not None:
            # the initialization's reference frame gets its pose only now (as SlamSystem.process)
            ref_index, kf0 = self.tracker.last_init
            self.tracker.last_init = None
            kf = self.tracker.map.keyframes.get(kf0)
            if kf is not None:
                self._publish_pose(PoseRecord(ref_index, kf.timestamp, sm.invert_rigid(kf.T_cw), "OK", "",
                                              keyframe_id=kf0, ref_kf=kf0, T_cr=np.eye(4)))  # fmt: skip
        self._log_relocalization_attempts()
        self.frames_seen += 1
        self.frames_lost += res.state.value == "LOST"
        self.last_state, self.last_reason = res.state.value, res.reason
        self.last_index, self.last_timestamp = frame.index, frame.timestamp
        self._publish_pose(sm.pose_record_from_track_result(res))
        self.service.put(self._keys["status"], sm.status_to_proto(self.status()))

    def _log_relocalization_attempts(self) -> None:
        """A success is an event worth a line; a failed attempt is one per LOST frame (debug)."""
        if self.relocalizer is None:
            return
        for att in self.relocalizer.attempts:
            if att.ok:
                self.relocalizations += 1
                log_event(self.log, "relocalized", run=self.run, frame=att.frame_index, keyframe=att.keyframe,
                          inliers=att.inliers, candidates=att.candidates)  # fmt: skip
            else:
                log_event(self.log, "relocalization failed", logging.DEBUG, run=self.run, frame=att.frame_index,
                          candidates=att.candidates, reason=att.reason)  # fmt: skip
        # kept for these lines only: a run LOST for hours must not grow a list
        self.relocalizer.attempts.clear()

    def relocalization_stats(self) -> dict:
        return {"enabled": self.relocalizer is not None, "relocalizations": self.relocalizations}

    def join(self, timeout_s: float) -> None:
        self._thread.join(timeout_s)


class TrackerService:
    def __init__(self, config: TrackerServiceConfig, session, log: logging.Logger):
        import cv2  # noqa: F401  the heavy imports now, not inside the first frame's Zenoh callback
        import hetslam.tracking.tracker  # noqa: F401
        import hetslam.tracking.relocalization  # noqa: F401
        from hetslam.io import find_settings, load_settings
        from hetslam.services.pool import WorkerPool

        self.config = config
        self.session = session
        self.log = log
        self.service_id = config.service_id or f"tracker-{socket.gethostname()}-{os.getpid()}"
        keys.check_segment("service id", self.service_id)
        self.settings = load_settings(find_settings(config.settings))  # a file path as is, or a shipped name
        if config.ros2:
            from hetslam.ros.extra import require_ros_extra

            require_ros_extra("the tracker's ros2 setting")  # at start, not in the first run's thread
        self.stopping = threading.Event()
        self.rejected: Counter = Counter()  # (stream, code) -> messages dropped
        self.runs: dict[str, RunTracker] = {}
        self._runs_lock = threading.Lock()
        self.limits = ImageLimits(config.max_frame_bytes, config.max_frame_pixels)
        # runs closed for idleness and runs refused (over max_runs): name -> why, oldest dropped first
        self.closed_runs: collections.OrderedDict[str, str] = collections.OrderedDict()
        self.refused_runs: collections.OrderedDict[str, str] = collections.OrderedDict()
        self.runs_opened = self.runs_closed_idle = 0
        self._put_lock = threading.Lock()
        # once per process: every run's Relocalizer shares the vocabulary (read-only)
        self.components = SlamComponents(SlamOptions(relocalization=config.relocalization, accel=config.accel,
                                                     loop_closing=False, vocabulary=config.vocabulary or None))
        self.vocabulary = self.components.vocabulary
        self.pool = WorkerPool(session, timeout_s=config.pool_timeout_s, device_type=config.device_type,
                               fallback=config.worker_fallback)  # fmt: skip
        self._subs: list = []
        self._health: HealthQueryable | None = None

    def start(self) -> None:
        self._subs = [
            self.session.declare_subscriber(keys.all_runs("frames"), self._on_frame),
            self.session.declare_subscriber(keys.all_runs("map"), self._on_map),
        ]
        self._health = HealthQueryable(self.session, "tracker", self.service_id, self.describe)
        log_event(self.log, "ready", service_id=self.service_id, settings=str(self.settings.path),
                  wait_for_mapper=self.config.wait_for_mapper, ring_size=self.config.ring_size,
                  relocalization=self.config.relocalization, vocabulary=self.config.vocabulary or "shipped")  # fmt: skip

    def put(self, key: str, msg) -> None:
        put_result(self.session, self._put_lock, key, msg, self.log)

    def _reject(self, stream: str, key, exc: Exception) -> None:
        code = getattr(exc, "code", "MALFORMED")
        self.rejected[(stream, code)] += 1
        log_event(self.log, f"dropped a {stream} message", logging.WARNING, key=str(key), code=code, error=str(exc))

    def _decode_run_sample(self, sample, stream: str, msg_type):
        run, got = keys.parse_run_key(sample.key_expr)
        msg = codec.decode(sample.payload, sample.encoding, msg_type)
        if msg.run != run:
            raise MalformedMessageError(f"{msg_type.DESCRIPTOR.name} names run {msg.run!r} but came on {sample.key_expr}")
        return run, msg

    def _on_frame(self, sample) -> None:
        try:
            n = len(sample.payload)
            if n > self.config.max_frame_bytes:  # before protobuf parses (and copies) it
                raise FrameTooLargeError(f"frame message of {n} bytes, over the limit of {self.config.max_frame_bytes} "
                                         "(max_frame_bytes)")  # fmt: skip
            run, msg = self._decode_run_sample(sample, "frames", frames_pb2.Frame)
            self._check_run_open(run)
            if run not in self.runs:
                self._check_room(run)  # before decoding: a refused run's frames cost no decode
            frame = sm.frame_from_proto(msg, self.limits)
            rt = self._run(run, frame)
            if not rt.offer(frame):  # it closed for idleness between the lookup and the offer
                raise RunRefusedError(f"run {run!r} was closed (no frame for {self.config.run_idle_timeout_s:g} s, "
                                      "run_idle_timeout_s); it takes no more frames: start a new run", "RUN_CLOSED")  # fmt: skip
        except (WireError, BadKeyError) as exc:
            self._reject("frames", sample.key_expr, exc)
            if getattr(exc, "code", "") == "TOO_LARGE":  # so that the feeder can learn why no pose comes
                try:
                    _remember(self.refused_runs, keys.parse_run_key(sample.key_expr)[0], str(exc))
                except BadKeyError:
                    pass
            return
        if run in self.refused_runs:  # an earlier refusal no longer holds
            with _NAMES_LOCK:
                self.refused_runs.pop(run, None)

    def _check_run_open(self, run: str) -> None:
        why = self.closed_runs.get(run)
        if why is not None:
            raise RunRefusedError(f"run {run!r} was closed ({why}); it takes no more frames: start a new run", "RUN_CLOSED")

    def _run(self, run: str, frame: sm.WireFrame) -> RunTracker:
        with self._runs_lock:
            rt = self.runs.get(run)
            if rt is None:
                self._check_run_open(run)
                self._check_room(run)
                h, w = frame.image.shape[:2]
                rt = self.runs[run] = RunTracker(self, run, self.settings.with_image_size(w, h), w, h)
                with _NAMES_LOCK:
                    self.refused_runs.pop(run, None)
                self.runs_opened += 1
                log_event(self.log, "new run", run=run, image=f"{w}x{h}", live_runs=len(self.runs))
            return rt

    def _check_room(self, run: str) -> None:
        if len(self.runs) >= self.config.max_runs:
            why = f"{len(self.runs)} runs are live, the limit is {self.config.max_runs} (max_runs)"
            _remember(self.refused_runs, run, why)
            raise RunRefusedError(f"run {run!r} refused: {why}", "TOO_MANY_RUNS")

    def close_idle_run(self, rt: RunTracker) -> None:
        """Called by a run's thread as it ends for idleness: forget the run (its Tracker, map replica
        and relocalizer database go with the RunTracker); the store keeps its records."""
        with self._runs_lock:
            if self.runs.get(rt.run) is rt:
                del self.runs[rt.run]
            why = f"no frame for {self.config.run_idle_timeout_s:g} s (run_idle_timeout_s)"
            _remember(self.closed_runs, rt.run, why)
            self.runs_closed_idle += 1
            live = len(self.runs)
        log_event(self.log, "run closed: idle", run=rt.run, frames_seen=rt.frames_seen, live_runs=live,
                  idle_timeout_s=self.config.run_idle_timeout_s)  # fmt: skip

    def _on_map(self, sample) -> None:
        try:
            run, msg = self._decode_run_sample(sample, "map", slam_pb2.MapUpdate)
            upd = sm.map_message_from_proto(msg)
        except (WireError, BadKeyError) as exc:
            self._reject("map", sample.key_expr, exc)
            return
        rt = self.runs.get(run)
        if rt is not None:
            rt.on_map_update(upd, bool(msg.map_missing))

    def describe(self) -> dict:
        return {
            "state": "stopping" if self.stopping.is_set() else "serving",
            "live_runs": len(self.runs),
            "threads": threading.active_count(),
            "run_threads": sum(t.name.startswith("track-") for t in threading.enumerate()),  # one per live run
            "trackers_in_memory": len(_LIVE_TRACKERS),  # a closed run's Tracker and map replica are freed
            "limits": {"max_runs": self.config.max_runs, "run_idle_timeout_s": self.config.run_idle_timeout_s,
                       "max_frame_bytes": self.config.max_frame_bytes, "max_frame_pixels": self.config.max_frame_pixels},
            "runs_opened": self.runs_opened,
            "runs_closed_idle": self.runs_closed_idle,
            "closed_runs": _newest(self.closed_runs, 50),
            "refused_runs": _newest(self.refused_runs, 50),
            "runs": {r: vars(rt.status()) | {"mapper_waits_timed_out": rt.mapper_waits_timed_out, "frames_again": rt.frames_again,
                                             "relocalization": rt.relocalization_stats(), "resumed": rt.resumed}
                     for r, rt in list(self.runs.items())},
            "rejected": {f"{s}/{c}": n for (s, c), n in self.rejected.items()},
            "pool": self.pool.stats(),
        }

    def stop(self, reason: str = "exit") -> None:
        log_event(self.log, "stopping", reason=reason)
        for sub in self._subs:
            sub.undeclare()
        self.stopping.set()
        for rt in list(self.runs.values()):
            rt.join(10)
        if self._health is not None:
            self._health.close()
        self.pool.close()
        log_event(self.log, "stopped", runs=sorted(self.runs), rejected=sum(self.rejected.values()))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hetslam-tracker", description=__doc__.splitlines()[0])
    p.add_argument("--config", help="YAML (overridden by HETSLAM_TRACKER_* env, overridden by flags)")
    p.add_argument("--service-id")
    p.add_argument("--mode", choices=["client", "peer"])
    p.add_argument("--connect", action="append")
    p.add_argument("--listen", action="append")
    p.add_argument("--settings")
    p.add_argument("--wait-for-mapper", dest="wait_for_mapper", action="store_const", const=True)
    p.add_argument("--realtime", dest="wait_for_mapper", action="store_const", const=False,
                   help="never wait for the mapper (live input)")
    p.add_argument("--mapper-wait-s", type=float)
    p.add_argument("--ring-size", type=int)
    p.add_argument("--pool-timeout-s", type=float)
    p.add_argument("--device-type")
    p.add_argument("--relocalization", dest="relocalization", action="store_const", const=True)
    p.add_argument("--no-relocalization", dest="relocalization", action="store_const", const=False,
                   help="a LOST run stays LOST instead of relocalizing on its map")
    p.add_argument("--vocabulary", help="ORB vocabulary file (.hsv) for relocalization (default: the shipped one)")
    p.add_argument("--accel", choices=ORB_BACKENDS + (POOL,),
                   help="where ORB extraction runs: in this process (default auto) or on the workers (pool)")
    p.add_argument("--ros2", dest="ros2", action="store_const", const=True,
                   help="also publish pose, path and tf as ROS 2 messages for zenoh-bridge-ros2dds (docs/ros.md)")
    p.add_argument("--max-frame-bytes", type=int, help="largest frame message accepted (bytes)")
    p.add_argument("--max-frame-pixels", type=int, help="largest image accepted (width x height)")
    p.add_argument("--max-runs", type=int, help=f"runs tracked at once (default {DEFAULT_MAX_RUNS})")
    p.add_argument("--run-idle-timeout-s", type=float,
                   help=f"close a run without a frame for this long (default {DEFAULT_RUN_IDLE_TIMEOUT_S:g} s)")
    p.add_argument("--log-level")
    return p


def main(argv: list[str] | None = None) -> int:
    from hetslam.services.process import run_service_process

    return run_service_process("tracker", build_parser(), TrackerServiceConfig, ENV_PREFIX, TrackerService, argv)


if __name__ == "__main__":
    sys.exit(main())
