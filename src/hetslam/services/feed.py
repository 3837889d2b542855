"""`hetslam feed`: publish a dataset, a video or a camera as the frames of one run.

Rates:
- "max": as fast as the pipeline accepts. Back-pressure: frame i+1 is sent only after the tracker
  published frame i's outcome (a Pose on hetslam/run/<run>/poses), and the tracker itself waits
  for the mapper when it needs a keyframe (its wait_for_mapper), so no frame is ever dropped and a
  run gives the in-process offline run's result.
- "realtime" (the default for a camera; "native" is its earlier name): at the source's own frame rate
  (timestamps), never waiting; frames the tracker could not take in time are replaced by fresher ones
  (state DROPPED, counted in the status).

A tracker that restarts (supervised by `hetslam up`) loses the frame it was tracking: at rate max,
while a frame's pose is late the feeder asks the tracker's health every RESEND_CHECK_S, and when a
tracker process with a new start time answers, sends that frame again (counted in `resent`), so
every frame gets an outcome (docs/deploy.md, "Supervision"). At the realtime rate frames sent while
no tracker ran have no outcome; the summary says how many.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hetslam.errors import DatasetError, FrameError
from hetslam.transport import codec, keys
from hetslam.transport import slam_messages as sm
from hetslam.transport.errors import ServiceUnavailableError, WireError
from hetslam.services.pacing import RATES, is_camera, paced
from hetslam.transport.proto_gen import slam_pb2

log = logging.getLogger("hetslam.feed")


@dataclass
class FeedSummary:
    run: str
    rate: str
    sent: int = 0
    bad_frames: int = 0
    outcomes: dict[int, str] = field(default_factory=dict)  # frame index -> state of its latest Pose
    reasons: dict[int, str] = field(default_factory=dict)
    wall_s: float = 0.0
    resent: int = 0  # frames sent again: to a restarted tracker, or late (lost on the bus)

    @property
    def states(self) -> Counter:
        return Counter(self.outcomes.values())

    @property
    def fps(self) -> float:
        return self.sent / self.wall_s if self.wall_s > 0 else 0.0


def source_frames(source: str, fps: float | None = None, topic: str | None = None) -> tuple[Iterator, float | None]:
    """(index, timestamp, image) of a dataset folder, a video file, a ROS bag's image topic, or a
    camera ("camera:N" or "N": a cv2.VideoCapture index). -> (iterator, number of frames or None for a camera)."""
    if is_camera(source):
        return _camera(int(source.split(":")[-1])), None
    from hetslam.io import open_dataset

    ds = open_dataset(source, fps=fps, topic=topic)

    def frames():
        it = iter(ds)
        while True:
            try:
                f = next(it)
            except StopIteration:
                return
            except FrameError as exc:
                yield exc
                continue
            yield f.index, f.timestamp, f.image

    return frames(), len(ds)


def _camera(index: int) -> Iterator:
    import cv2

    cap = cv2.VideoCapture(index)
    if not cap.isOpened():
        raise DatasetError(f"camera {index}: cv2.VideoCapture cannot open it")
    t0, i = time.monotonic(), 0
    try:
        while True:
            ok, img = cap.read()
            if not ok:
                return
            yield i, time.monotonic() - t0, cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img
            i += 1
    finally:
        cap.release()


class _Outcomes:
    """Poses of one run as they arrive (a subscriber callback)."""

    def __init__(self, session, run: str, summary: FeedSummary):
        self.summary = summary
        self._cond = threading.Condition()
        self.rejected = 0
        self._sub = session.declare_subscriber(keys.poses(run), self._on_pose)

    def _on_pose(self, sample) -> None:
        try:
            _, rec = sm.pose_from_proto(codec.decode(sample.payload, sample.encoding, slam_pb2.Pose))
        except WireError:
            self.rejected += 1
            return
        with self._cond:
            self.summary.outcomes[rec.frame_index] = rec.state
            self.summary.reasons[rec.frame_index] = rec.reason
            self._cond.notify_all()

    def wait_for(self, index: int, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while index not in self.summary.outcomes:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
            return True

    def close(self) -> None:
        self._sub.undeclare()


RESEND_CHECK_S = 2.0  # how often a late frame's wait asks the trackers' health (restart? refusal?)
RESEND_LATE_S = 10.0  # a frame this late is sent again (the tracker takes a frame it has only once)


def _tracker_health(session) -> list[dict]:
    from hetslam.services.health import query_health

    return query_health(session, "tracker", timeout_s=1.0)


def _tracker_started(session, found: list[dict] | None = None) -> tuple | None:
    """The start times of the tracker processes that answer now (None: none answers)."""
    found = _tracker_health(session) if found is None else found
    return tuple(sorted(float(h.get("started_at", 0.0)) for h in found)) if found else None


def _refusal(found: list[dict], run: str) -> str | None:
    for h in found:
        for field_name in ("refused_runs", "closed_runs"):
            why = (h.get(field_name) or {}).get(run)
            if why:
                return why
    return None


def tracker_refusal(session, run: str) -> str | None:
    """Why a tracker refused `run` (over its max_runs, or closed for idleness), from its health; None
    when no tracker lists it."""
    return _refusal(_tracker_health(session), run)


def feed(session, source: str, run: str, rate: str = "max", max_frames: int | None = None, encoding: str = "png",
         frame_timeout_s: float = 300.0, wait_tracker_s: float = 30.0, progress=None,
         topic: str | None = None, ros2_in: dict | None = None) -> FeedSummary:
    """Publish `source` as run `run`; -> FeedSummary with every frame's outcome.

    max: waits up to frame_timeout_s for each frame's pose (ServiceUnavailableError past it).
    realtime / native: paces by the source's timestamps and, at the end, waits for the last frame's pose.
    progress: optional callable(summary, index, state) called after each frame.
    topic: a ROS bag's image topic (the tracker takes the camera from its own settings).
    ros2_in: frames from a ROS 2 camera through zenoh-bridge-ros2dds instead of `source`: the
    keyword arguments of hetslam.services.ros2_topics.Ros2ImageSource (topic, compressed, idle_s, ...)."""
    from hetslam.services.health import wait_for_service

    if rate not in RATES:
        raise DatasetError(f"rate {rate!r} is not one of {', '.join(RATES)}")
    keys.check_segment("run", run)
    if ros2_in is not None:
        from hetslam.services.ros2_topics import Ros2ImageSource

        frames = Ros2ImageSource(session, **ros2_in).frames()
    else:
        frames, _ = source_frames(source, topic=topic)
    wait_for_service(session, "tracker", wait_tracker_s)  # its frames subscriber is declared by then
    trackers = _tracker_started(session)
    summary = FeedSummary(run, rate)
    outcomes = _Outcomes(session, run, summary)
    import zenoh

    # BLOCK: a frame is never silently dropped on the way (freshness is the tracker's ring's job)
    publisher = session.declare_publisher(keys.frames(run), congestion_control=zenoh.CongestionControl.BLOCK)
    time.sleep(0.2)  # the poses subscription reaches the router before the first frame
    t_start = time.monotonic()
    ts0 = None
    last_index = None
    try:
        for item in frames:
            if max_frames is not None and summary.sent >= max_frames:
                break
            if isinstance(item, Exception):  # unreadable, or over the image limits (hetslam.io.image_limits)
                summary.bad_frames += 1
                log.warning("frame skipped: %s", item)
                continue
            index, ts, image = item
            if paced(rate):
                ts0 = ts if ts0 is None else ts0
                delay = (ts - ts0) - (time.monotonic() - t_start)
                if delay > 0:
                    time.sleep(delay)
            payload, enc = codec.encode(sm.frame_to_proto(run, index, ts, np.asarray(image), encoding))
            publisher.put(payload, encoding=enc)
            summary.sent += 1
            last_index = index
            if rate == "max":
                trackers, arrived = _wait_or_resend(session, outcomes, publisher, run, index, payload, enc, trackers,
                                                    frame_timeout_s, summary)  # fmt: skip
            if rate == "max" and not arrived:
                raise ServiceUnavailableError(f"run {run}: no pose for frame {index} within {frame_timeout_s:.0f} s "
                                              "(is the tracker running?)")  # fmt: skip
            if progress is not None:
                progress(summary, index, summary.outcomes.get(index, ""))
        if last_index is not None and paced(rate) and not outcomes.wait_for(last_index, frame_timeout_s):
            raise ServiceUnavailableError(f"run {run}: no pose for the last frame {last_index} within {frame_timeout_s:.0f} s")
        summary.wall_s = time.monotonic() - t_start
        time.sleep(0.2)  # the last poses (and a late reference-frame pose) arrive
    finally:
        publisher.undeclare()
        outcomes.close()
    return summary


def _wait_or_resend(session, outcomes, publisher, run, index, payload, enc, trackers, timeout_s, summary):
    """Wait for frame `index`'s pose; while it is late, ask the trackers' health: a tracker that
    refused the run (over its max_runs, or closed for idleness) ends the feed with its reason
    (ServiceUnavailableError) instead of a silent wait of timeout_s. The frame is sent again to each
    tracker process that started since (a restart lost it), and every RESEND_LATE_S while it stays
    late (the frame or its pose may have been lost on the bus, e.g. while the router restarted; a
    tracker that has the frame already tracks it once and publishes its outcome again).
    -> (tracker start times seen, arrived)."""
    deadline = time.monotonic() + timeout_s
    sent_at = time.monotonic()
    while True:
        left = deadline - time.monotonic()
        if outcomes.wait_for(index, min(RESEND_CHECK_S, max(left, 0.0))):
            return trackers, True
        if left <= 0:
            return trackers, False
        found = _tracker_health(session)
        why = _refusal(found, run)
        if why is not None:
            raise ServiceUnavailableError(f"run {run}: the tracker refused frame {index}: {why}")
        now = _tracker_started(session, found)
        restarted = now is not None and now != trackers and trackers is not None
        if restarted or (now is not None and time.monotonic() - sent_at >= RESEND_LATE_S):
            publisher.put(payload, encoding=enc)
            summary.resent += 1
            sent_at = time.monotonic()
        if now is not None:
            trackers = now


def summary_lines(s: FeedSummary) -> list[str]:
    states = ", ".join(f"{k} {v}" for k, v in sorted(s.states.items()))
    missing = s.sent - len(s.outcomes)
    return [f"run {s.run}: {s.sent} frames sent at rate {s.rate} in {s.wall_s:.1f} s ({s.fps:.2f} frames/s); "
            f"outcomes: {states or 'none'}" + (f"; {missing} without an outcome" if missing > 0 else "")
            + (f"; {s.bad_frames} unreadable frames skipped" if s.bad_frames else "")
            + (f"; {s.resent} frames sent again (to a restarted tracker, or late)" if s.resent else "")]  # fmt: skip


def default_run_name(source: str) -> str:
    name = Path(source).name or "run"
    return "".join(c if c.isalnum() or c in "_.-" else "_" for c in name)
