"""The local-mapping state machine (ORB-SLAM2 LocalMapping): keyframes in, map updates out.

It owns the authoritative map of one run. `receive()` takes tracker messages; `step()` processes
one queued keyframe and emits a MapUpdate. Whoever assembles the run decides which thread calls it.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from typing import Callable


from hetslam.camera import PinholeCamera
from hetslam.map import MAPPER, IdAllocator, InitialMap, KeyFrame, Map, MapPoint, NewKeyFrame, ResetMap, ScalePyramid
from hetslam.map.bundle import optimize_map
from hetslam.map.messages import KeyFrameState
from hetslam.mapping.culling import cull_keyframes, cull_recent_points
from hetslam.mapping.fusion import search_in_neighbours
from hetslam.mapping.new_points import create_new_points
from hetslam.optimize.bundle import LOCAL_BA_SOLVER, SOLVERS

LOCAL_BA_ITERATIONS = 5
# ORB-SLAM2 optimizes every covisible keyframe; with Python building the GTSAM graph the window is
# capped (the rest of the covisible keyframes still enter, held fixed, through their observations).
MAX_LOCAL_BA_KEYFRAMES = 15


def keyframe_from_state(s: KeyFrameState) -> KeyFrame:
    return KeyFrame(s.id, s.frame_index, s.timestamp, s.T_cw.copy(), s.uv, s.uvu, s.octave, s.angle, s.desc,
                    s.point_ids.copy())


class LocalMapper:
    def __init__(self, camera: PinholeCamera, pyramid: ScalePyramid, emit: Callable[[object], None], run: str = "default",
                 local_ba: bool = True, loop_closer=None, ba_solver: str = LOCAL_BA_SOLVER) -> None:
        self.camera = camera
        self.pyramid = pyramid
        self.emit = emit
        self.run = run
        self.local_ba = local_ba
        if ba_solver not in SOLVERS:
            raise ValueError(f"LocalMapper: ba_solver must be one of {SOLVERS}, got {ba_solver!r}")
        self.ba_solver = ba_solver  # the local BA's LM: gtsam | schur (optimize/bundle.py)
        self.point_ids = IdAllocator(MAPPER)
        self.queue: deque[NewKeyFrame] = deque()
        self.busy = False
        self.timings: list[dict[str, float]] = []
        # set by the tracker when it wants a keyframe while this mapper is busy (ORB-SLAM2's mbAbortBA;
        # an Event shared with the tracker's process in the concurrent modes, None: never interrupted)
        self.abort_ba = None
        self.interrupted_ba = 0
        # ORB-SLAM2's tracker sees new points as soon as CreateNewMapPoints made them (one shared map);
        # here they cross as a MapUpdate, so where tracking runs beside mapping (the concurrent modes,
        # the services) one goes out before local BA too, not only after it. Off in sync (repeatable).
        self.early_update = False
        # Loop closing (hetslam.loop.LoopCloser; None: off) runs inline after each keyframe (sync mode)
        # unless loop_queue is set: then each processed keyframe is handed to it and step() goes on
        # (hetslam.system.loop_thread.LoopClosingThread, ORB-SLAM2's LoopClosing::InsertKeyFrame).
        self.loop_closer = loop_closer
        self.loop_queue: Callable[[int], None] | None = None
        # held while this object changes the map; other threads of the process (loop closing, global
        # BA) hold it to read or correct it (ORB-SLAM2's mMutexMapUpdate)
        self.map_lock = threading.RLock()
        self._new_map()

    def __getstate__(self) -> dict:
        # the mapper process sends this object back pickled: locks and the thread hook stay behind
        state = dict(self.__dict__)
        state.pop("map_lock", None)
        state["loop_queue"] = None
        state["abort_ba"] = None
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self.map_lock = threading.RLock()

    def _new_map(self) -> None:
        self.map = Map(self.pyramid, self.run)
        self.recent: dict[int, int] = {}
        self.first_kf = -1

    def adopt_map(self, the_map: Map, loop_edges=()) -> None:
        """Own an existing (loaded) map and continue it: new point ids continue past its ids."""
        self.queue.clear()
        self.map = the_map
        self.recent = {}
        roots = [k for k in the_map.keyframes if the_map.parent.get(k, -1) not in the_map.keyframes]
        self.first_kf = min(roots) if roots else -1
        self.point_ids.skip_past(the_map.points)
        if self.loop_closer is not None:
            self.loop_closer.adopt(the_map, loop_edges)

    def _vocabulary(self):
        """The loop closer's vocabulary, else the shipped one (triangulation matching uses its nodes)."""
        if self.loop_closer is not None and getattr(self.loop_closer, "vocab", None) is not None:
            return self.loop_closer.vocab
        if getattr(self, "_own_vocab", None) is None:
            from hetslam.vocab.fileformat import load_default_vocabulary

            self._own_vocab = load_default_vocabulary()
        return self._own_vocab

    @property
    def idle(self) -> bool:
        return not self.queue and not self.busy

    def receive(self, msg) -> None:
        with self.map_lock:
            if isinstance(msg, InitialMap):
                self._load_initial(msg)
            elif isinstance(msg, NewKeyFrame):
                self.queue.append(msg)
            elif isinstance(msg, ResetMap):
                self.queue.clear()
                self._new_map()

    def _load_initial(self, msg: InitialMap) -> None:
        self._new_map()
        for ps in msg.points:
            self.map.points[ps.id] = MapPoint(ps.id, ps.pos.copy(), ps.desc.copy(), ps.first_kf, ps.ref_kf,
                                              ps.normal.copy(), ps.min_dist, ps.max_dist)
        for ks in msg.keyframes:
            self.map.add_keyframe(keyframe_from_state(ks))
            self.map.parent[ks.id] = ks.parent
        self.first_kf = msg.keyframes[0].id
        # A map resent by the tracker (this mapper restarted) holds points an earlier mapper made:
        # new ids continue past them. Without this a restarted mapper's new points took ids of
        # existing ones, and a keyframe's observations then named points that were gone (KeyError
        # 1099511627777 = MAPPER << 40 | 1 in the next local BA, every keyframe from then on).
        self.point_ids.skip_past(self.map.points)
        self.map._reset_changes()

    def step(self) -> bool:
        """Process one queued keyframe. Returns False when there was none."""
        if not self.queue:
            return False
        self.busy = True
        try:
            with self.map_lock:
                msg = self.queue.popleft()
                self._process(msg)
                kf_id = msg.keyframe.id
                checked = self.loop_closer is not None and kf_id in self.map.keyframes
                if checked and self.loop_queue is None:
                    if self.loop_closer.process(self.map, kf_id, self.first_kf):
                        self.emit(self.map.take_update(processed_keyframe=kf_id))
            if checked and self.loop_queue is not None:
                self.loop_queue(kf_id)
        finally:
            self.busy = False
        return True

    def _ba_interrupted(self) -> bool:
        return self.abort_ba is not None and self.abort_ba.is_set()

    def _process(self, msg: NewKeyFrame) -> None:
        t0 = time.perf_counter()
        if self.abort_ba is not None:
            self.abort_ba.clear()  # set when this keyframe was sent; from now on it means "another one"
        kf = keyframe_from_state(msg.keyframe)
        for pid, n in msg.visible_delta.items():
            if pid in self.map.points:
                self.map.points[pid].visible += n
        for pid, n in msg.found_delta.items():
            if pid in self.map.points:
                self.map.points[pid].found += n
        self.map.add_keyframe(kf)
        self.map.update_points(kf.tracked_points())
        t1 = time.perf_counter()
        cull_recent_points(self.map, self.recent, kf.id)
        for pid in create_new_points(self.map, kf, self.camera, self.point_ids, vocab=self._vocabulary()):
            self.recent[pid] = kf.id
        if not self.queue:
            search_in_neighbours(self.map, kf, self.camera)
        if self.early_update:
            self.emit(self.map.take_update())  # processed_keyframe -1: the keyframe is not done yet
        t2 = time.perf_counter()
        # a keyframe arrived, or the tracker wants one, since this keyframe began: no local BA now
        # (ORB-SLAM2 skips it when CheckNewKeyFrames(), and stops a running one on mbAbortBA)
        interrupted = self._ba_interrupted()
        if not self.queue and not interrupted and self.local_ba and len(self.map.keyframes) > 2:
            local = [kf.id] + self.map.best_covisibles(kf.id, MAX_LOCAL_BA_KEYFRAMES - 1)
            optimize_map(self.map, self.camera, fixed={self.first_kf}, iterations=LOCAL_BA_ITERATIONS, kf_subset=local,
                         should_stop=self._ba_interrupted if self.abort_ba is not None else None,
                         solver=self.ba_solver)
            interrupted = self._ba_interrupted()
        if interrupted:
            self.interrupted_ba += 1
        t3 = time.perf_counter()
        if not self.queue:
            cull_keyframes(self.map, kf, self.first_kf)
        t4 = time.perf_counter()
        self.timings.append({
            "new_keyframe_processing": (t1 - t0) * 1e3,
            "map_point_culling_new_points": (t2 - t1) * 1e3,
            "local_ba": (t3 - t2) * 1e3,
            "keyframe_culling": (t4 - t3) * 1e3,
            "local_mapping_total": (t4 - t0) * 1e3,
        })
        self.emit(self.map.take_update(processed_keyframe=kf.id))

