"""The viewer's hand-over queue (never blocks, drops frames first, counts), the observer that never
blocks the run even when its logging is stuck, and the pure parts of the viewer's map model."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from hetslam.map.messages import InitialMap, KeyFrameState, MapUpdate, PointState, ResetMap
from hetslam.system.observer import FrameView
from hetslam.viewer.drop_queue import FRAME, MAP, DropQueue
from hetslam.viewer.model import MapModel, covisible_pairs, observation_counts
from hetslam.viewer.rerun_log import keypoint_states, observation_colors


def test_full_queue_drops_the_oldest_frames_and_keeps_map_items():
    q = DropQueue(capacity=4)
    q.put(MAP, "m0")
    for i in range(10):
        q.put(FRAME, f"f{i}")
    q.put(MAP, "m1")
    got = [q.get(timeout_s=0)[1] for _ in range(len(q))]
    assert got == ["m0", "f8", "f9", "m1"]  # each new item took the place of the oldest frame
    assert q.dropped[FRAME] == 8 and q.dropped[MAP] == 0
    assert q.put_count == {FRAME: 10, MAP: 2}


def test_queue_of_map_items_only_drops_an_incoming_frame_then_the_oldest_map_item():
    q = DropQueue(capacity=2)
    q.put(MAP, "a"), q.put(MAP, "b")
    q.put(FRAME, "f")
    assert q.dropped[FRAME] == 1 and len(q) == 2
    q.put(MAP, "c")
    assert q.dropped[MAP] == 1
    assert [q.get(timeout_s=0)[1] for _ in range(2)] == ["b", "c"]


def test_closed_queue_hands_out_what_is_left_then_none_and_refuses_more():
    q = DropQueue(capacity=3)
    q.put(FRAME, 1)
    q.close()
    q.put(FRAME, 2)
    assert q.get() == (FRAME, 1) and q.get() is None
    assert q.dropped[FRAME] == 1
    with pytest.raises(ValueError, match="kind"):
        q.put("image", 3)


class _StuckSink:
    """A viewer sink whose logging hangs until released (a viewer that cannot keep up at all)."""

    def __init__(self) -> None:
        self.release = threading.Event()
        self.entered = threading.Event()
        self.frames = 0
        self.frames_logged = 0

    def frame(self, v) -> None:
        self.entered.set()
        self.release.wait(30)
        self.frames += 1

    def start(self, run, camera) -> None:
        pass

    def map_message(self, msg) -> None:
        pass

    def log_map(self, force=False) -> None:
        pass


class _Rec:
    def flush(self) -> None:
        pass

    def disconnect(self) -> None:
        pass


def _view(i: int) -> FrameView:
    return FrameView(i, i / 10, "OK", "", np.eye(4), 100, -1, {"tracking_total": 1.0})


def test_observer_never_blocks_the_run_when_logging_is_stuck():
    from hetslam.viewer.observer import RerunObserver

    obs = RerunObserver(None, _Rec(), capacity=8)
    stuck = _StuckSink()
    obs.sink = stuck
    obs.on_frame(_view(0))
    assert stuck.entered.wait(10)  # the viewer thread now hangs inside frame 0

    def run_frames() -> None:
        for i in range(1, 201):
            obs.on_frame(_view(i))

    t = threading.Thread(target=run_frames)
    t.start()
    t.join(20)
    assert not t.is_alive(), "on_frame blocked the caller"
    assert len(obs.queue) == 8 and obs.queue.dropped[FRAME] == 200 - 8
    stuck.release.set()
    obs.close()
    assert stuck.frames == 1 + 8


def test_observation_counts_count_keyframes_not_keypoints():
    ids = np.array([3, 5, 9])
    kf_a = np.array([3, 5, -1, 5])  # a point seen twice by one keyframe counts once
    kf_b = np.array([9, 3, 7])  # 7 is no longer a map point
    assert observation_counts(ids, [kf_a, kf_b]).tolist() == [2, 1, 1]
    assert observation_counts(ids, []).tolist() == [0, 0, 0]


def test_covisible_pairs_need_min_weight_shared_points():
    a, b, c = np.arange(0, 120), np.arange(10, 130), np.arange(100, 300)
    assert covisible_pairs([a, b, c], 100) == [(0, 1)]  # a-b share 110, b-c 30, a-c 20
    assert covisible_pairs([a, b, c], 20) == [(0, 1), (0, 2), (1, 2)]


def test_keypoint_states_and_colours():
    pids = np.array([4, 8, -1, -1])
    outl = np.array([False, False, True, False])
    st = keypoint_states(pids, outl, first_kf={4: 0, 8: 2}, newest_kf=2)
    assert st.tolist() == [0, 1, 2, 3]  # matched, new (made by the newest keyframe), outlier, unmatched
    col = observation_colors(np.array([1, 10, 50]))
    assert col.shape == (3, 3) and (col[1] == col[2]).all() and not (col[0] == col[1]).all()


def _ks(kid: int, pids, parent: int = -1, x: float = 0.0) -> KeyFrameState:
    n = len(pids)
    T = np.eye(4)
    T[0, 3] = -x
    return KeyFrameState(kid, kid, kid / 10, T, np.zeros((n, 2)), np.zeros((n, 2)), np.zeros(n, int), np.zeros(n),
                         np.zeros((n, 32), np.uint8), np.asarray(pids, np.int64), parent)


def _ps(pid: int, first_kf: int = 0) -> PointState:
    return PointState(pid, np.array([pid, 0.0, 5.0]), np.zeros(32, np.uint8), np.array([0, 0, 1.0]), 1, 9, first_kf,
                      first_kf)


def test_map_model_follows_initial_map_updates_and_reset():
    m = MapModel()
    m.apply(InitialMap("r", [_ks(0, [1, 2]), _ks(1, [1, 2], parent=0, x=1.0)], [_ps(1), _ps(2)]))
    m.apply(MapUpdate("r", 1, keyframes=[_ks(2, [2, 3], parent=1, x=2.0)], points=[_ps(3, 2)], removed_points=[1]))
    ids, pos, counts = m.point_arrays()
    assert ids.tolist() == [2, 3] and counts.tolist() == [3, 1]
    assert m.keyframe_arrays()[1][:, 0].tolist() == [0.0, 1.0, 2.0]
    assert m.spanning_tree_edges().shape == (2, 2, 3)
    m.apply(ResetMap("r"))
    assert not m.points and not m.keyframes and m.resets == 1


def test_map_model_draws_a_loop_between_its_keyframes():
    from hetslam.store.records import LoopRecord
    from hetslam.viewer.model import stored_loop

    m = MapModel()
    m.apply(InitialMap("r", [_ks(0, [1]), _ks(5, [1], parent=0, x=3.0)], [_ps(1)]))
    assert m.apply(stored_loop(LoopRecord(5, 0, 50, 0, 40, 1.01)))
    edges = m.loop_edges()
    assert edges.shape == (1, 2, 3) and edges[0, 0, 0] == 3.0 and edges[0, 1, 0] == 0.0
