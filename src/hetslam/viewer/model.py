"""The viewer's own picture of a run's map, built from the map messages alone (the tracker's and the
mapper's maps are never read from the viewer's thread).

It keeps per keyframe its pose, associations and spanning-tree parent, per map point its position
and first keyframe, and the closed loops; from these it derives what is drawn: how many keyframes
observe each point, the covisibility weights and the spanning-tree edges (pure numpy on the kept
arrays)."""

from __future__ import annotations

import pickle
from dataclasses import dataclass, field

import numpy as np

from hetslam.map.messages import InitialMap, MapUpdate, NewKeyFrame, ResetMap
from hetslam.viewer.drop_queue import MAP

# ORB-SLAM2's MapDrawer draws covisibility edges of at least 100 shared points
COVISIBILITY_DRAW_WEIGHT = 100


@dataclass
class ViewKeyframe:
    id: int
    frame_index: int
    timestamp: float
    T_cw: np.ndarray
    point_ids: np.ndarray
    parent: int
    _unique: np.ndarray | None = None

    @property
    def unique_points(self) -> np.ndarray:
        """Its map point ids, sorted, each once (computed once: a keyframe's state is replaced, never changed)."""
        if self._unique is None:
            self._unique = np.unique(self.point_ids[self.point_ids >= 0])
        return self._unique

    @property
    def center(self) -> np.ndarray:
        c = self.__dict__.get("_center")  # computed once: a ViewKeyframe's pose is never changed
        if c is None:
            R, t = self.T_cw[:3, :3], self.T_cw[:3, 3]
            c = self.__dict__["_center"] = -R.T @ t
        return c


@dataclass
class Loop:
    kf: int
    loop_kf: int
    frame_index: int
    loop_frame_index: int
    matches: int
    scale: float


@dataclass
class MapDelta:
    """A map message cut down to what the viewer draws (compact(): no descriptors or keypoints, points as
    arrays), so that handing it to the viewer's process costs ~1/20 of pickling the message."""

    reset: bool  # InitialMap, ResetMap: the run's map starts over first
    keyframes: list[ViewKeyframe]
    point_ids: np.ndarray  # (M,) int64, new or changed points
    pos: np.ndarray  # (M,3)
    first_kf: np.ndarray  # (M,) int64
    removed_points: np.ndarray  # (R,) int64, removed or merged into another
    removed_keyframes: np.ndarray


def compact(msg) -> MapDelta | None:
    """A MapDelta of InitialMap / NewKeyFrame / ResetMap / MapUpdate; None for anything else."""
    if isinstance(msg, ResetMap):
        return MapDelta(True, [], np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0, np.int64),
                        np.zeros(0, np.int64), np.zeros(0, np.int64))
    if isinstance(msg, NewKeyFrame):
        kfs, pts, removed, removed_kfs = [msg.keyframe], [], [], []
    elif isinstance(msg, (InitialMap, MapUpdate)):
        kfs, pts = msg.keyframes, msg.points
        removed = list(msg.removed_points) + list(msg.replaced_points) if isinstance(msg, MapUpdate) else []
        removed_kfs = list(msg.removed_keyframes) if isinstance(msg, MapUpdate) else []
    else:
        return None
    views = [ViewKeyframe(ks.id, ks.frame_index, ks.timestamp, np.asarray(ks.T_cw, float),
                          np.asarray(ks.point_ids, np.int64), ks.parent) for ks in kfs]
    return MapDelta(isinstance(msg, InitialMap), views, np.fromiter((p.id for p in pts), np.int64, len(pts)),
                    np.array([p.pos for p in pts], float).reshape(-1, 3),
                    np.fromiter((p.first_kf for p in pts), np.int64, len(pts)),
                    np.asarray(removed, np.int64), np.asarray(removed_kfs, np.int64))


def pickled_map_item(msg) -> bytes:
    """(MAP, compact(msg)) pickled, as the viewer's process reads its items (child.read_item). The mapper's
    process runs this on each of its map updates (ViewerProcess.map_update_preparer)."""
    return pickle.dumps((MAP, compact(msg) or msg), protocol=pickle.HIGHEST_PROTOCOL)


def stored_loop(rec) -> Loop:
    """A store's LoopRecord (hetslam.store.records) as the viewer's Loop."""
    return Loop(int(rec.kf_id), int(rec.loop_kf), int(rec.frame_index), int(rec.loop_frame_index), int(rec.matches),
                float(rec.scale))


@dataclass
class MapModel:
    keyframes: dict[int, ViewKeyframe] = field(default_factory=dict)
    points: dict[int, np.ndarray] = field(default_factory=dict)  # id -> (3,) world position
    first_kf: dict[int, int] = field(default_factory=dict)  # point id -> keyframe that created it
    loops: list[Loop] = field(default_factory=list)
    resets: int = 0

    # ---- messages in ---------------------------------------------------------------------------
    def apply(self, msg) -> bool:
        """Take one map message (or its MapDelta, or a loop record); returns whether the drawn map changed."""
        if hasattr(msg, "loop_kf") and hasattr(msg, "kf"):  # hetslam.loop.LoopClosure or a stored loop
            self.loops.append(Loop(int(msg.kf), int(msg.loop_kf), int(msg.frame_index), int(msg.loop_frame_index),
                                   int(msg.matches), float(msg.scale)))
            return True
        d = msg if isinstance(msg, MapDelta) else compact(msg)
        if d is None:
            return False
        if d.reset:
            self.keyframes.clear(), self.points.clear(), self.first_kf.clear()
            self.resets += not d.keyframes  # ResetMap (an InitialMap starts over with its keyframes)
        for pid, pos, fk in zip(d.point_ids.tolist(), d.pos, d.first_kf.tolist()):
            self.points[pid] = pos
            self.first_kf.setdefault(pid, fk)
        for kf in d.keyframes:
            self.keyframes[kf.id] = kf
        for pid in d.removed_points.tolist():
            self.points.pop(pid, None)
            self.first_kf.pop(pid, None)
        for kid in d.removed_keyframes.tolist():
            self.keyframes.pop(kid, None)
        return True

    def put_keyframe_pose(self, kf_id: int, frame_index: int, timestamp: float, T_cw: np.ndarray) -> None:
        """A keyframe known by its pose only (a stored run: the store keeps no associations)."""
        old = self.keyframes.get(kf_id)
        pids = old.point_ids if old is not None else np.zeros(0, np.int64)
        parent = old.parent if old is not None else -1
        self.keyframes[kf_id] = ViewKeyframe(kf_id, frame_index, timestamp, np.asarray(T_cw, float), pids, parent)

    # ---- what is drawn -------------------------------------------------------------------------
    def point_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """-> ids (M,), positions (M,3), observing keyframes per point (M,) (from the associations)."""
        ids = np.fromiter(self.points, np.int64, len(self.points))
        order = np.argsort(ids)
        pos = np.stack(list(self.points.values())).reshape(-1, 3)[order] if len(ids) else np.zeros((0, 3))
        ids = ids[order]
        return ids, pos, observation_counts(ids, [kf.unique_points for kf in self.keyframes.values()], unique=True)

    def keyframe_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """-> ids (K,) by id, camera centres (K,3)."""
        ids = np.array(sorted(self.keyframes), np.int64)
        return ids, np.array([self.keyframes[k].center for k in ids], float).reshape(-1, 3)

    def spanning_tree_edges(self) -> np.ndarray:
        """(E,2,3) segments from each keyframe's centre to its parent's."""
        segs = [(kf.center, self.keyframes[kf.parent].center) for kf in self.keyframes.values()
                if kf.parent in self.keyframes and kf.parent != kf.id]
        return np.array(segs, float).reshape(-1, 2, 3)

    def covisibility_edges(self, min_weight: int = COVISIBILITY_DRAW_WEIGHT) -> np.ndarray:
        """(E,2,3) segments between keyframes sharing at least min_weight points."""
        ids = sorted(self.keyframes)
        pairs = covisible_pairs([self.keyframes[k].unique_points for k in ids], min_weight, unique=True)
        return np.array([(self.keyframes[ids[a]].center, self.keyframes[ids[b]].center) for a, b in pairs],
                        float).reshape(-1, 2, 3)

    def loop_edges(self) -> np.ndarray:
        segs = [(self.keyframes[lp.kf].center, self.keyframes[lp.loop_kf].center) for lp in self.loops
                if lp.kf in self.keyframes and lp.loop_kf in self.keyframes]
        return np.array(segs, float).reshape(-1, 2, 3)

    def newest_keyframe(self) -> int:
        return max(self.keyframes) if self.keyframes else -1


def observation_counts(point_ids: np.ndarray, associations: list[np.ndarray], unique: bool = False) -> np.ndarray:
    """For sorted point ids (M,), how many of the keyframes' association arrays contain each
    (unique: the arrays already hold each id once, no -1)."""
    counts = np.zeros(len(point_ids), np.int64)
    if not associations or not len(point_ids):
        return counts
    # a point appears at most once per keyframe: unique per keyframe, then count over keyframes
    seen = np.concatenate(associations if unique else [np.unique(a[a >= 0]) for a in associations])
    if not len(seen):
        return counts
    u, c = np.unique(seen, return_counts=True)
    at = np.searchsorted(point_ids, u)
    ok = (at < len(point_ids)) & (point_ids[np.minimum(at, len(point_ids) - 1)] == u)
    counts[at[ok]] = c[ok]
    return counts


def covisible_pairs(associations: list[np.ndarray], min_weight: int, unique: bool = False) -> list[tuple[int, int]]:
    """Index pairs (a < b) of association arrays that share at least min_weight point ids: one sparse
    product of the keyframe x point incidence matrix (a few ms for a hundred keyframes)."""
    from scipy.sparse import csr_matrix

    sets = associations if unique else [np.unique(a[a >= 0]) for a in associations]
    if len(sets) < 2:
        return []
    cols = np.concatenate(sets)
    if not len(cols):
        return []
    _, col = np.unique(cols, return_inverse=True)
    row = np.repeat(np.arange(len(sets)), [len(s) for s in sets])
    A = csr_matrix((np.ones(len(col), np.int32), (row, col)), shape=(len(sets), int(col.max()) + 1))
    W = (A @ A.T).tocoo()
    keep = (W.row < W.col) & (W.data >= min_weight)
    return sorted(zip(W.row[keep].tolist(), W.col[keep].tolist()))
