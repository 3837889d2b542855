"""Loop closing beside local mapping: ORB-SLAM2's LoopClosing::Run in a thread of its own and
RunGlobalBundleAdjustment in one more, inside the mapper's process (the concurrent modes' child
process, the services' mapper). The sync mode does not use this: there LocalMapper.step() runs the
LoopCloser inline after each keyframe, global BA included, so runs repeat exactly.

Who owns what (docs/architecture.md, "Threads and processes"):
- local mapping (the thread that calls LocalMapper.step(): the mapper process's main loop, the
  services' run thread) holds `mapper.map_lock` while it processes a keyframe, then hands the
  keyframe to `LoopClosingThread.insert` (LocalMapper.loop_queue) and never waits for loop closing;
  between two keyframes it calls `LocalMappingStop.pause_if_requested()`.
- loop closing (`LoopClosingThread`) owns the LoopCloser: its keyframe database, consistency groups,
  loops and timings. The keyframe's bag of words is computed without the map held; detection and
  Compute Sim3 read the map under map_lock; a loop correction first stops local mapping (ORB-SLAM2
  RequestStop / isStopped: local mapping finishes its current keyframe, then pauses), holds
  map_lock while it corrects, starts the global BA and releases local mapping.
- global BA (one thread per closed loop, hetslam.loop.global_ba): copies the problem under map_lock,
  solves it with the map free, then stops local mapping and merges under map_lock (keyframes and
  points added meanwhile corrected through the spanning tree). A newer loop or a reset makes its
  result be dropped (ORB-SLAM2 mbStopGBA / mnFullBAIdx; the solve stops at its next LM iteration).
Every MapUpdate is taken and emitted with map_lock held, so updates leave in the order of the changes
they carry, whichever thread made them. map_lock is ORB-SLAM2's mMutexMapUpdate, held coarsely: a
Python map is dicts that must not change while another thread iterates them.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from typing import Callable

from hetslam.loop.global_ba import global_ba_problem, merge_global_ba, solve_global_ba


class LocalMappingStop:
    """ORB-SLAM2 LocalMapping RequestStop / Stop / isStopped / Release / isFinished between threads.

    Requests are counted: a loop correction and a global BA merge may both want local mapping
    stopped, and it stays paused until every request is released (ORB-SLAM2 has one flag, so the
    first Release frees it for both)."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._requests = 0
        self._stopped = False
        self._finished = False

    # ---- the requesting side (loop closing, global BA) ----------------------------------------
    def request_stop(self) -> None:
        with self._cond:
            self._requests += 1
            self._cond.notify_all()

    def wait_stopped(self, timeout_s: float | None = None) -> bool:
        """Block until local mapping has paused (or finished: nothing left to pause). False on timeout."""
        with self._cond:
            return self._cond.wait_for(lambda: self._stopped or self._finished, timeout_s)

    def release(self) -> None:
        with self._cond:
            if self._requests <= 0:
                raise RuntimeError("release() without a matching request_stop()")
            self._requests -= 1
            self._cond.notify_all()

    # ---- the local mapping side ----------------------------------------------------------------
    def pause_if_requested(self) -> bool:
        """Between two keyframes: if a stop is requested, pause until every request is released.
        Returns whether it paused."""
        with self._cond:
            if self._requests == 0 or self._finished:
                return False
            self._stopped = True
            self._cond.notify_all()
            self._cond.wait_for(lambda: self._requests == 0)
            self._stopped = False
            return True

    def set_finished(self) -> None:
        """Local mapping has ended: a requester waiting for it to stop goes on (ORB-SLAM2 isFinished)."""
        with self._cond:
            self._finished = True
            self._cond.notify_all()

    @property
    def stop_requested(self) -> bool:
        return self._requests > 0

    @property
    def is_stopped(self) -> bool:
        return self._stopped


class LoopClosingThread:
    """Runs mapper.loop_closer on the keyframes local mapping hands over (module doc)."""

    def __init__(self, mapper, stop: LocalMappingStop, on_loop: Callable | None = None,
                 name: str = "hetslam-loop-closing") -> None:
        if mapper.loop_closer is None:
            raise ValueError("LoopClosingThread needs a LocalMapper with a loop_closer")
        self.mapper = mapper
        self.closer = mapper.loop_closer
        self.stop = stop
        self.on_loop = on_loop  # (LoopClosure, timing dict) after a correction, in this thread
        self.inserted = 0   # keyframes handed over by local mapping
        self.skipped = 0    # ... of which culled (or reset away) before the check reached them
        self.gba_dropped = 0
        self.error: str | None = None
        self._queue: deque[int] = deque()
        self._cond = threading.Condition()
        self._busy = False
        self._closing = False
        self._gba_lock = threading.Lock()
        self._gba_idx = 0
        self._gba_thread: threading.Thread | None = None
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        mapper.loop_queue = self.insert
        self._thread.start()

    # ---- called by local mapping ---------------------------------------------------------------
    def insert(self, kf_id: int) -> None:
        """LoopClosing::InsertKeyFrame: queue and return."""
        with self._cond:
            self._queue.append(int(kf_id))
            self.inserted += 1
            self._cond.notify_all()

    def reset(self) -> None:
        """A new map (ResetMap / InitialMap): forget the queue, drop a running global BA's result."""
        with self._cond:
            self.skipped += len(self._queue)
            self._queue.clear()
        self._drop_gba()

    # ---- state ---------------------------------------------------------------------------------
    @property
    def pending(self) -> int:
        """Keyframes queued or being checked, plus a global BA still running."""
        gba = self._gba_thread is not None and self._gba_thread.is_alive()
        return len(self._queue) + int(self._busy) + int(gba)

    def idle(self) -> bool:
        return self.pending == 0

    def close(self, timeout_s: float = 600.0) -> None:
        """Finish what is queued (and the global BA), then end the thread."""
        with self._cond:
            self._closing = True
            self._cond.notify_all()
        self._thread.join(timeout_s)
        gba = self._gba_thread
        if gba is not None:
            gba.join(timeout_s)
        if self.mapper.loop_queue == self.insert:
            self.mapper.loop_queue = None

    # ---- the loop-closing thread ---------------------------------------------------------------
    def _run(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._queue or self._closing)
                if not self._queue:
                    return
                kf_id = self._queue.popleft()
                self._busy = True
            try:
                self._check(kf_id)
            except Exception as exc:  # reported by whoever runs local mapping (mapper_process, services)
                self.error = f"loop closing failed at keyframe {kf_id}: {exc!r}"
            finally:
                with self._cond:
                    self._busy = False
                    self._cond.notify_all()

    def _check(self, kf_id: int) -> None:
        m, closer = self.mapper, self.closer
        with m.map_lock:
            the_map = m.map
            kf = the_map.keyframes.get(kf_id)
        if kf is None:
            self.skipped += 1
            return
        timing: dict[str, float] = {}
        t0 = time.perf_counter()
        bow_feat = closer.vocab.transform(kf.desc)  # descriptors never change: no map needed
        timing["keyframe_bow"] = (time.perf_counter() - t0) * 1e3
        with m.map_lock:
            if the_map is not m.map or kf_id not in the_map.keyframes:
                self.skipped += 1
                return
            accepted = closer.detect(the_map, kf_id, timing, bow_feat)
            cand = closer.compute_sim3(the_map, kf_id, accepted, timing) if accepted else None
        if cand is None:
            closer.record_timing(timing)
            return
        # CorrectLoop: a running global BA is dropped; local mapping finishes its keyframe and pauses
        self._drop_gba()
        self.stop.request_stop()
        record = None
        try:
            self.stop.wait_stopped()
            with m.map_lock:
                if the_map is m.map and kf_id in the_map.keyframes and cand.kf in the_map.keyframes:
                    record = closer.correct_loop(the_map, kf_id, cand, timing)
                    m.emit(the_map.take_update())
                    if closer.global_ba and m.first_kf in the_map.keyframes:
                        self._start_gba(the_map, m.first_kf, record, timing)
                closer.record_timing(timing)
        finally:
            self.stop.release()
        if record is not None and self.on_loop is not None:
            self.on_loop(record, timing)

    # ---- global BA -----------------------------------------------------------------------------
    def _drop_gba(self) -> None:
        with self._gba_lock:
            self._gba_idx += 1

    def _start_gba(self, the_map, first_kf: int, record, timing: dict) -> None:
        with self._gba_lock:
            self._gba_idx += 1
            idx = self._gba_idx
        t = threading.Thread(target=self._run_gba, args=(idx, the_map, first_kf, record, timing),
                             name="hetslam-global-ba", daemon=True)
        self._gba_thread = t
        t.start()

    def _current(self, idx: int) -> bool:
        with self._gba_lock:
            return idx == self._gba_idx

    def _run_gba(self, idx: int, the_map, first_kf: int, record, timing: dict) -> None:
        m = self.mapper
        try:
            t0 = time.perf_counter()
            with m.map_lock:
                if the_map is not m.map:
                    return
                problem = global_ba_problem(the_map, {first_kf})
            if problem is None:
                return
            result = solve_global_ba(problem, self.closer.camera, self.closer.global_ba_iterations,
                                     should_stop=lambda: not self._current(idx))
            if not self._current(idx):
                self.gba_dropped += 1
                return
            self.stop.request_stop()
            try:
                self.stop.wait_stopped()
                with m.map_lock:
                    if not self._current(idx) or the_map is not m.map:
                        self.gba_dropped += 1
                        return
                    merge_global_ba(the_map, problem, result)
                    record.global_ba = True
                    timing["global_ba"] = (time.perf_counter() - t0) * 1e3
                    m.emit(the_map.take_update())
            finally:
                self.stop.release()
        except Exception as exc:
            self.error = f"global BA failed: {exc!r}"


__all__ = ["LocalMappingStop", "LoopClosingThread"]
