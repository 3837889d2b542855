"""One SLAM run: a tracker and a local mapper joined by channels.

This object owns the mapper's child process (concurrent modes: tracking and mapping on their own
cores, as ORB-SLAM2's threads, without sharing an interpreter lock) — the components themselves
have none. In synchronous mode the mapper processes each keyframe in this process before the next
frame is tracked, which makes runs repeatable.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from hetslam.io.settings import Settings
from hetslam.map.messages import InitialMap, MapUpdate
from hetslam.system.channel import InMemoryChannel
from hetslam.system.components import DEFAULTS, SlamComponents, SlamOptions
from hetslam.system.components import tracker_config  # noqa: F401  (its old home: benchmarks that also run older trees import it here)
from hetslam.tracking.state import TrackingState, TrackResult


@dataclass
class FrameRecord:
    index: int
    timestamp: float
    state: str
    reason: str
    n_tracked: int
    ref_kf: int
    T_cr: np.ndarray | None
    T_cw_live: np.ndarray | None
    timings_ms: dict[str, float] = field(default_factory=dict)


MODES = ("offline", "realtime", "live", "sync")


class SlamSystem:
    """mode: "offline" — mapper concurrent, a needed keyframe waits for it (datasets; the default);
    "realtime" — mapper concurrent, no waiting (as ORB-SLAM2's threads), every frame handed in tracked;
    "live" — as realtime; the caller hands in the newest frame of a camera and records the frames it
    dropped (record_dropped; hetslam.system.live releases a dataset at its timestamps);
    "sync" — the mapper processes each keyframe before the next frame (repeatable)."""

    def __init__(self, settings: Settings, run: str = "default", mode: str = "offline",
                 run_job: Callable | None = None, options: SlamOptions = DEFAULTS, vocabulary=None, load_map=None,
                 need_vocabulary: bool = False, **tracker_overrides) -> None:
        """options: relocalization, loop closing, local BA, ORB backend (system/components.py, the
        services' defaults too); vocabulary: a loaded Vocabulary (default: options.vocabulary or the
        shipped one, loaded when a part needs it, or need_vocabulary: saving the map); load_map: start
        from a saved map."""
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        self.settings = settings
        self.run = run
        self.mode = mode
        self.concurrent = mode != "sync"
        self.to_mapper = InMemoryChannel()
        self.to_tracker = InMemoryChannel()
        self.components = SlamComponents(options, vocabulary,
                                         need_vocabulary=need_vocabulary or load_map is not None)
        self.vocabulary = self.components.vocabulary
        self.relocalizer = self.components.relocalizer()
        self._proc = None  # the mapper's child process in the concurrent modes
        # an observer (system/observer.py, e.g. the viewer) sees frames and map messages; None: no one
        self.observer = None
        self._loops_seen = 0  # sync mode: loops of the inline loop closer already shown to the observer
        self.tracker = self.components.tracker(settings, self._to_mapper, run=run, relocalizer=self.relocalizer,
                                               run_job=run_job, mapper_idle=self._mapper_idle,
                                               wait_for_mapper=self._wait_mapper_idle if mode == "offline" else None,
                                               interrupt_mapper=self._interrupt_mapper, mapper_backlog=self._mapper_backlog,
                                               **tracker_overrides)
        self.mapper = self.components.local_mapper(settings, self.to_tracker.send, run=run, pyramid=self.tracker.pyramid)
        if load_map is not None:
            self._adopt_loaded_map(load_map)
        self.records: list[FrameRecord] = []
        # wall time from the first frame handed in to the end of finish(): the run's throughput
        self._started: float | None = None
        self._finished: float | None = None
        self._error: BaseException | None = None
        if self.concurrent:
            from hetslam.system.mapper_process import MapperProcess

            self._proc = MapperProcess(self.mapper)

    def _adopt_loaded_map(self, path) -> None:
        """Tracker and mapper each get their own copy of a saved map (the replica and the owner)."""
        from hetslam.map.persistence import load_map

        kw = {"camera": self.settings.camera, "pyramid": self.tracker.pyramid, "vocabulary": self.vocabulary,
              "run": self.run}
        tracker_copy = load_map(path, **kw)
        mapper_copy = load_map(path, **kw)
        self.tracker.adopt_map(tracker_copy.map)
        self.mapper.adopt_map(mapper_copy.map, loop_edges=mapper_copy.loop_edges)

    # ---- mapper side -------------------------------------------------------------------------
    def _to_mapper(self, msg) -> None:
        if self.observer is not None:
            self.observer.on_map_message(msg)
        if self._proc is not None:
            self._proc.send(msg)
        else:
            self.to_mapper.send(msg)

    def _mapper_idle(self) -> bool:
        if self._proc is not None:
            return self._proc.idle()
        return self.to_mapper.empty() and self.mapper.idle

    def _interrupt_mapper(self) -> None:
        if self._proc is not None:
            self._proc.interrupt_ba()

    def _mapper_backlog(self) -> int:
        if self._proc is not None:
            return self._proc.backlog()
        return len(self.mapper.queue)  # sync: the mapper has run before each frame is tracked

    def _wait_mapper_idle(self) -> None:
        while not self._mapper_idle() and self._error is None:
            if self._proc is None:
                time.sleep(0.001)
                continue
            # blocks until the child sends something (it does after every keyframe) instead of
            # spinning on both shared cores; also notices a child that failed or died
            self._proc.poll(timeout_s=0.05)
            if self._proc.error is not None:
                break
        self._check_mapper()

    def _run_mapper_now(self) -> None:
        for msg in self.to_mapper.drain():
            self.mapper.receive(msg)
        while self.mapper.step():
            pass

    def _check_mapper(self) -> None:
        if self._proc is not None and self._proc.error is not None and self._error is None:
            self._error = RuntimeError(self._proc.error)
        if self._error is not None:
            raise RuntimeError(f"local mapping failed: {self._error!r}") from self._error

    def attach_observer(self, observer) -> None:
        """Show the run to `observer` (system/observer.py) from the next frame on. One that names a
        map_update_preparer gets it applied to each map update in the mapper's process."""
        self.observer = observer
        preparer = getattr(observer, "map_update_preparer", None)
        if preparer and self._proc is not None:
            self._proc.prepare_updates_with(preparer)

    # ---- tracker side ------------------------------------------------------------------------
    def _drain_updates(self) -> list[tuple[object, object]]:
        """The mapper's messages since the last call, each with what the observer's preparer made of it
        in the mapper's process (None in sync mode, or without a preparer)."""
        if self._proc is not None:
            return self._proc.drain_prepared()
        return [(msg, None) for msg in self.to_tracker.drain()]

    def process(self, index: int, timestamp: float, image: np.ndarray) -> TrackResult:
        if self._started is None:
            self._started = time.perf_counter()
        self._check_mapper()
        for msg, prepared in self._drain_updates():
            if isinstance(msg, MapUpdate):
                self.tracker.on_map_update(msg)
            if self.observer is not None:  # map updates and closed loops (LoopClosure)
                self.observer.on_map_message(msg, prepared)
        res = self.tracker.track(index, timestamp, image)
        if res.state == TrackingState.OK and self.tracker.last_init is not None:
            ref_index, kf0 = self.tracker.last_init
            self.tracker.last_init = None
            for rec in self.records:
                if rec.index == ref_index:
                    rec.state, rec.ref_kf, rec.T_cr = TrackingState.OK.value, kf0, np.eye(4)
                    rec.reason = "first keyframe of the initial map"
        self.records.append(FrameRecord(index, timestamp, res.state.value, res.reason, res.n_tracked, res.ref_kf,
                                        res.T_cr, res.T_cw, res.timings_ms))
        if self.observer is not None:
            from hetslam.system.observer import frame_view

            self.observer.on_frame(frame_view(res, self.tracker.last, image))
        if not self.concurrent:
            self._run_mapper_now()
            self._observe_inline_loops()
        return res

    def _observe_inline_loops(self) -> None:
        """sync mode: loops the inline loop closer closed since the last frame go to the observer
        (the concurrent modes' child process sends them beside its map updates)."""
        lc = self.mapper.loop_closer
        if self.observer is None or lc is None:
            return
        if len(lc.loops) < self._loops_seen:  # a map reset started the loop list over
            self._loops_seen = 0
        for loop in lc.loops[self._loops_seen:]:
            self.observer.on_map_message(loop)
        self._loops_seen = len(lc.loops)

    def record_dropped(self, index: int, timestamp: float, reason: str) -> None:
        """A frame of live input the tracker never saw (a newer one replaced it): state DROPPED."""
        if self._started is None:
            self._started = time.perf_counter()
        self.records.append(FrameRecord(index, timestamp, "DROPPED", reason, 0, -1, None, None))

    def finish(self) -> None:
        """Let the mapper process what is queued; in the concurrent modes take its final state back."""
        if self._proc is not None:
            result = self._proc.finish()
            if result is not None:
                result.emit = self.to_tracker.send
                self.mapper = result
        else:
            self._run_mapper_now()
            self._observe_inline_loops()
        if self.observer is not None:  # the map updates that came after the last frame, then the final map
            for msg, prepared in self._drain_updates():
                self.observer.on_map_message(msg, prepared)
            # whole, as an InitialMap (start over with this): exact even if the observer dropped updates
            m = self.mapper.map
            self.observer.on_map_message(InitialMap(self.run, [m.keyframe_state(k) for k in sorted(m.keyframes)],
                                                    [m.point_state(p) for p in sorted(m.points)]))
        self._finished = time.perf_counter()
        self._check_mapper()

    @property
    def wall_s(self) -> float | None:
        """Seconds from the first frame to the end of finish() (None before a frame was processed)."""
        if self._started is None:
            return None
        return (self._finished if self._finished is not None else time.perf_counter()) - self._started

    def close(self) -> None:
        """Stop the mapper; after an interruption first take back what it mapped, so outputs keep it."""
        if self._proc is not None:
            if self._proc.result is None and self._proc.error is None:
                try:
                    self.finish()
                except Exception:  # already failing: the caller's error is the one to report
                    pass
            self._proc.close()

    # ---- results -----------------------------------------------------------------------------
    def frame_poses(self) -> tuple[np.ndarray, np.ndarray]:
        """(stamps, T_wc) of every tracked frame, placed on the mapper's final keyframe poses."""
        stamps, poses = [], []
        the_map = self.mapper.map
        for rec in self.records:
            if rec.T_cr is None or rec.ref_kf < 0:
                continue
            T_kw = the_map.keyframe_pose(rec.ref_kf)
            if T_kw is None:
                continue
            stamps.append(rec.timestamp)
            poses.append(np.linalg.inv(rec.T_cr @ T_kw))
        return np.array(stamps), np.array(poses).reshape(-1, 4, 4)

    def keyframe_poses(self) -> tuple[np.ndarray, np.ndarray]:
        kfs = sorted(self.mapper.map.keyframes.values(), key=lambda k: k.frame_index)
        return np.array([k.timestamp for k in kfs]), np.array([np.linalg.inv(k.T_cw) for k in kfs]).reshape(-1, 4, 4)

    def map_points(self) -> tuple[np.ndarray, np.ndarray]:
        """-> ids (M,) int64, positions (M,3) of the mapper's map points, ordered by id (as the store's)."""
        pts = self.mapper.map.points
        ids = np.array(sorted(pts), dtype=np.int64)
        return ids, np.array([pts[i].pos for i in ids]).reshape(-1, 3)
