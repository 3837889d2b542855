"""The map: keyframes, map points, their observations, covisibility and the spanning tree.

One class serves both sides: the mapper owns the authoritative map and turns its changes into
MapUpdate messages (take_update); the tracker keeps a replica and applies them (apply_update).
"""

from __future__ import annotations

from collections import Counter, defaultdict

import numpy as np

from hetslam.features import hamming_matrix
from hetslam.map.entities import KeyFrame, MapPoint
from hetslam.map.messages import KeyFrameState, MapUpdate, PointState
from hetslam.map.point_table import PointTable
from hetslam.map.pyramid import ScalePyramid

COVISIBILITY_MIN_WEIGHT = 15  # ORB-SLAM2 UpdateConnections keeps edges with at least 15 shared points


class Map:
    def __init__(self, pyramid: ScalePyramid, run: str = "default") -> None:
        self.run = run
        self.pyramid = pyramid
        self.keyframes: dict[int, KeyFrame] = {}
        self.points: dict[int, MapPoint] = {}
        self.parent: dict[int, int] = {}  # spanning tree: kf id -> parent kf id (-1 for the root)
        # Keyframes culled from the map keep their pose relative to their parent, so frames that used
        # them as reference can still be placed (ORB-SLAM2's mTcp).
        self.culled_rel: dict[int, tuple[int, np.ndarray]] = {}
        # Covisibility weights (shared points per keyframe pair), kept up to date on every observation
        # change so neighbour queries cost a sort, not a pass over all points (ORB-SLAM2's connections).
        self._covis: defaultdict[int, Counter] = defaultdict(Counter)
        self._merged_into: dict[int, int] = {}  # every replacement ever made, for resolve()
        self._seq = 0
        self._table: PointTable | None = None
        self._reset_changes()

    def enable_point_table(self) -> None:
        """Serve point_arrays from a columnar copy kept current by the change marks (PointTable): for a
        map that gathers many points per frame (the tracker's replica), and whose point changes all go
        through Map methods, apply_update, or a dirty_points mark."""
        if self._table is None:
            self._table = PointTable()

    # ---- change tracking (mapper side) -------------------------------------------------------
    def _reset_changes(self, point_state_changed: bool = True) -> None:
        """Forget the change marks. point_state_changed=False: the marked points changed only their
        observations (the tracker adding its keyframe), so the point table need not re-read them."""
        if self._table is not None and point_state_changed and hasattr(self, "dirty_points"):
            self._table.mark_stale(self.dirty_points)
            self._table.mark_stale(self.removed_points)
        self.dirty_kfs: set[int] = set()
        self.dirty_points: set[int] = set()
        self.removed_points: set[int] = set()
        self.removed_kfs: set[int] = set()
        self.replaced: dict[int, int] = {}

    def take_update(self, processed_keyframe: int = -1) -> MapUpdate:
        self._seq += 1
        kfs = [self.keyframe_state(k) for k in sorted(self.dirty_kfs) if k in self.keyframes]
        pts = [self.point_state(p) for p in sorted(self.dirty_points) if p in self.points]
        upd = MapUpdate(
            run=self.run,
            seq=self._seq,
            keyframes=kfs,
            points=pts,
            removed_points=sorted(self.removed_points),
            removed_keyframes=sorted(self.removed_kfs),
            replaced_points=dict(self.replaced),
            processed_keyframe=processed_keyframe,
        )
        self._reset_changes()
        return upd

    def keyframe_state(self, kf_id: int) -> KeyFrameState:
        kf = self.keyframes[kf_id]
        return KeyFrameState(
            id=kf.id,
            frame_index=kf.frame_index,
            timestamp=kf.timestamp,
            T_cw=kf.T_cw.copy(),
            uv=kf.uv.copy(),
            uvu=kf.uvu.copy(),
            octave=kf.octave.copy(),
            angle=kf.angle.copy(),
            desc=kf.desc.copy(),
            point_ids=kf.point_ids.copy(),
            parent=self.parent.get(kf.id, -1),
        )

    def point_state(self, pt_id: int) -> PointState:
        p = self.points[pt_id]
        return PointState(p.id, p.pos.copy(), p.desc.copy(), p.normal.copy(), p.min_dist, p.max_dist, p.first_kf, p.ref_kf)

    # ---- replica side ------------------------------------------------------------------------
    def apply_update(self, upd: MapUpdate) -> None:
        """Bring a replica up to date with the owner's changes."""
        if self._table is not None:
            # the table's rows straight from the states (the fields the objects get below), rather than
            # marking the points stale and reading them back from the objects at the next gather
            self._table.write(upd.points)
            self._table.mark_stale(upd.removed_points)
        points = self.points
        for ps in upd.points:
            p = points.get(ps.id)
            if p is None:
                points[ps.id] = MapPoint(ps.id, ps.pos, ps.desc, ps.first_kf, ps.ref_kf, ps.normal, ps.min_dist, ps.max_dist)
            else:
                p.pos, p.desc, p.normal, p.min_dist, p.max_dist, p.ref_kf = ps.pos, ps.desc, ps.normal, ps.min_dist, ps.max_dist, ps.ref_kf
        for ks in upd.keyframes:
            kf = self.keyframes.get(ks.id)
            if kf is None:
                kf = KeyFrame(ks.id, ks.frame_index, ks.timestamp, ks.T_cw, ks.uv, ks.uvu, ks.octave, ks.angle, ks.desc,
                              np.full(len(ks.uv), -1, np.int64))
                self.keyframes[kf.id] = kf
            kf.T_cw = ks.T_cw
            self._set_associations(kf, ks.point_ids)
            self.parent[kf.id] = ks.parent
        for old, new in upd.replaced_points.items():
            self._merged_into[old] = new
        for pid in upd.removed_points:
            self.erase_point(pid)
        for kid in upd.removed_keyframes:
            if kid in self.keyframes:
                self._drop_keyframe(kid)

    def _set_associations(self, kf: KeyFrame, point_ids: np.ndarray) -> None:
        """kf's observations become point_ids (ids the replica lacks become -1): first every changed
        keypoint's old point lets go of kf, then every new one links it, as _unlink and _link per
        keypoint would, with the covisibility counts changed once per other keyframe (an update
        changes ~500 keypoints of ~20 keyframes). Counts only fall while letting go and only rise
        while linking, so the totals give the same counts, the same emptied keys, and the same key
        order in every Counter (new keys enter in first-sighting order) as the per-keypoint steps."""
        new = np.asarray(point_ids, np.int64).copy()
        changed = np.flatnonzero(new != kf.point_ids)
        if not len(changed):
            kf.point_ids = new
            return
        kid, points = kf.id, self.points
        changed_l = changed.tolist()
        dropped: list[int] = []  # other keyframes of the points kf let go of, once per observation
        unlinked = False
        for pid, idx in zip(kf.point_ids[changed].tolist(), changed_l):
            p = points.get(pid)
            if p is not None and p.observations.get(kid) == idx:
                del p.observations[kid]
                dropped.extend(p.observations)
                unlinked = True
        if unlinked:
            self._covis_lower(kid, dropped)
        added: list[int] = []
        linked = False
        for pid, idx in zip(new[changed].tolist(), changed_l):
            p = points.get(pid)
            if p is None:
                new[idx] = -1
                continue
            obs = p.observations
            if kid not in obs:
                added.extend(obs)
                linked = True
            obs[kid] = idx
        if linked:
            self._covis_raise(kid, added)
        kf.point_ids = new

    def _covis_raise(self, kid: int, others: list[int]) -> None:
        """kid's covisibility with each keyframe in `others` (one entry per point they now share) up
        by its count, both ways: the counts of one _link per point, changed once per keyframe."""
        covis = self._covis
        mine = covis[kid]
        for other, n in Counter(others).items():
            mine[other] += n
            covis[other][kid] += n

    def _covis_lower(self, kid: int, others: list[int]) -> None:
        """_covis_raise's inverse (one entry per point they no longer share); a count that reaches 0
        leaves its Counter, as _unlink removes it."""
        covis = self._covis
        mine = covis[kid]
        for other, n in Counter(others).items():
            theirs = covis[other]
            if mine[other] - n <= 0:
                mine.pop(other, None)
            else:
                mine[other] -= n
            if theirs[kid] - n <= 0:
                theirs.pop(kid, None)
            else:
                theirs[kid] -= n

    # ---- observations: the only place that changes them, so covisibility stays exact ----------
    def _link(self, p: MapPoint, kf_id: int, idx: int) -> None:
        if kf_id in p.observations:
            p.observations[kf_id] = idx
            return
        covis = self._covis
        mine = covis[kf_id]
        for other in p.observations:
            mine[other] += 1
            covis[other][kf_id] += 1
        p.observations[kf_id] = idx

    def _unlink(self, p: MapPoint, kf_id: int) -> int | None:
        idx = p.observations.pop(kf_id, None)
        if idx is None:
            return None
        covis = self._covis
        mine = covis[kf_id]
        for other in p.observations:
            theirs = covis[other]
            mine[other] -= 1
            if mine[other] <= 0:
                del mine[other]
            theirs[kf_id] -= 1
            if theirs[kf_id] <= 0:
                del theirs[kf_id]
        return idx

    # ---- building ----------------------------------------------------------------------------
    def add_keyframe(self, kf: KeyFrame) -> None:
        """Insert a keyframe and the observations its point_ids name; set its spanning-tree parent."""
        self.keyframes[kf.id] = kf
        ids = kf.point_ids.copy()
        kf.point_ids = np.full(kf.n, -1, np.int64)
        self._link_new_keyframe(kf, ids)
        if kf.id not in self.parent:
            best = self.best_covisibles(kf.id, 1, min_weight=1)
            self.parent[kf.id] = best[0] if best else -1
        self.dirty_kfs.add(kf.id)

    def _link_new_keyframe(self, kf: KeyFrame, ids: np.ndarray) -> None:
        """add_observation for every keypoint of kf with a live point in ids (a point named twice gets
        its first keypoint), with the covisibility counts added once per other keyframe instead of
        once per observation (a new keyframe links ~1000 points of ~5-10 observations each). The
        counts, and the order in which keys enter each Counter (most_common's tie order), are those
        of one _link per point: kf's Counter takes the others in first-sighting order, and every
        other's Counter takes kf once, at the end."""
        kid, points = kf.id, self.points
        idxs = np.flatnonzero(ids >= 0)
        others: list[int] = []
        linked_idx: list[int] = []
        linked_pid: list[int] = []
        for pid, idx in zip(ids[idxs].tolist(), idxs.tolist()):
            p = points.get(pid)
            if p is None or p.bad:
                continue
            obs = p.observations
            if kid in obs:
                continue
            others.extend(obs)
            obs[kid] = idx
            linked_idx.append(idx)
            linked_pid.append(pid)
        if not linked_pid:
            return
        self._covis_raise(kid, others)
        kf.point_ids[linked_idx] = linked_pid
        self.dirty_points.update(linked_pid)
        self.dirty_kfs.add(kid)

    def add_point(self, p: MapPoint) -> None:
        self.points[p.id] = p
        self.dirty_points.add(p.id)

    def add_observation(self, pt_id: int, kf_id: int, idx: int) -> None:
        p, kf = self.points[pt_id], self.keyframes[kf_id]
        self._link(p, kf_id, idx)
        kf.point_ids[idx] = pt_id
        self.dirty_points.add(pt_id)
        self.dirty_kfs.add(kf_id)

    def erase_observation(self, pt_id: int, kf_id: int) -> None:
        """Remove one observation; a point left with two or fewer observations is culled (ORB-SLAM2)."""
        p = self.points.get(pt_id)
        if p is None or kf_id not in p.observations:
            return
        idx = self._unlink(p, kf_id)
        kf = self.keyframes.get(kf_id)
        if kf is not None and kf.point_ids[idx] == pt_id:
            kf.point_ids[idx] = -1
            self.dirty_kfs.add(kf_id)
        self.dirty_points.add(pt_id)
        if p.n_obs <= 2:
            self.erase_point(pt_id)
        elif p.ref_kf == kf_id:
            p.ref_kf = next(iter(p.observations))

    def erase_point(self, pt_id: int) -> None:
        p = self.points.pop(pt_id, None)
        if p is None:
            return
        p.bad = True
        for kf_id, idx in list(p.observations.items()):
            self._unlink(p, kf_id)
            kf = self.keyframes.get(kf_id)
            if kf is not None and kf.point_ids[idx] == pt_id:
                kf.point_ids[idx] = -1
                self.dirty_kfs.add(kf_id)
        self.removed_points.add(pt_id)
        self.dirty_points.discard(pt_id)

    def replace_point(self, old_id: int, new_id: int, update_descriptor: bool = True) -> None:
        """Merge a duplicate: every observation of old moves to new (MapPoint::Replace).
        update_descriptor=False: the caller updates new's descriptor later (update_descriptors over
        all its merges at once), before anything reads it."""
        if old_id == new_id or old_id not in self.points or new_id not in self.points:
            return
        old, new = self.points[old_id], self.points[new_id]
        for kf_id, idx in list(old.observations.items()):
            self._unlink(old, kf_id)
            kf = self.keyframes.get(kf_id)
            if kf is None:
                continue
            if kf_id not in new.observations:
                kf.point_ids[idx] = new_id
                self._link(new, kf_id, idx)
            else:
                kf.point_ids[idx] = -1
            self.dirty_kfs.add(kf_id)
        new.visible += old.visible
        new.found += old.found
        self.points.pop(old_id)
        old.bad = True
        self.removed_points.add(old_id)
        self.replaced[old_id] = new_id
        self._merged_into[old_id] = new_id
        if update_descriptor:
            self.update_descriptor(new_id)
        self.dirty_points.add(new_id)

    def erase_keyframe(self, kf_id: int) -> None:
        """Cull a keyframe: its observations go, its children move to its parent (KeyFrame::SetBadFlag)."""
        kf = self.keyframes[kf_id]
        for idx in np.flatnonzero(kf.point_ids >= 0):
            self.erase_observation(int(kf.point_ids[idx]), kf_id)
        parent = self.parent.get(kf_id, -1)
        if parent in self.keyframes:
            T_pw = self.keyframes[parent].T_cw
            self.culled_rel[kf_id] = (parent, kf.T_cw @ np.linalg.inv(T_pw))
        for child, par in list(self.parent.items()):
            if par == kf_id:
                self.parent[child] = parent
                self.dirty_kfs.add(child)
        self._drop_keyframe(kf_id)
        self.removed_kfs.add(kf_id)

    def _drop_keyframe(self, kf_id: int) -> None:
        kf = self.keyframes.pop(kf_id)
        kf.bad = True
        for idx in np.flatnonzero(kf.point_ids >= 0):
            p = self.points.get(int(kf.point_ids[idx]))
            if p is not None:
                self._unlink(p, kf_id)
        for other in self._covis.pop(kf_id, {}):
            self._covis[other].pop(kf_id, None)
        self.parent.pop(kf_id, None)
        self.dirty_kfs.discard(kf_id)

    # ---- queries -----------------------------------------------------------------------------
    def covisibility(self, kf_id: int) -> Counter:
        """Other keyframes sharing points with kf_id, with the number of shared points."""
        return self._covis.get(kf_id, Counter())  # read-only view: kept exact by _link/_unlink

    def best_covisibles(self, kf_id: int, n: int | None = None, min_weight: int = COVISIBILITY_MIN_WEIGHT) -> list[int]:
        """Covisible keyframes by decreasing weight; if none reaches min_weight, the best one (ORB-SLAM2)."""
        ranked = self.covisibility(kf_id).most_common()
        kept = [k for k, w in ranked if w >= min_weight]
        if not kept and ranked:
            kept = [ranked[0][0]]
        return kept if n is None else kept[:n]

    def children(self, kf_id: int) -> list[int]:
        return [c for c, p in self.parent.items() if p == kf_id]

    def resolve(self, pt_id: int) -> int:
        """The id a (possibly replaced) point lives on as, or -1 if it is gone."""
        seen = 0
        while pt_id in self._merged_into and seen < 64:
            pt_id, seen = self._merged_into[pt_id], seen + 1
        return pt_id if pt_id in self.points else -1

    def keyframe_pose(self, kf_id: int) -> np.ndarray | None:
        """T_cw of a keyframe, also of a culled one through its parent chain."""
        T = np.eye(4)
        for _ in range(10000):
            if kf_id in self.keyframes:
                return T @ self.keyframes[kf_id].T_cw
            if kf_id not in self.culled_rel:
                return None
            kf_id, T_cp = self.culled_rel[kf_id]
            T = T @ T_cp
        return None

    # ---- point maintenance -------------------------------------------------------------------
    def update_descriptor(self, pt_id: int) -> None:
        """Representative descriptor: the one with least median distance to the others (ComputeDistinctiveDescriptors)."""
        p = self.points[pt_id]
        descs = [self.keyframes[k].desc[i] for k, i in p.observations.items() if k in self.keyframes]
        if not descs:
            return
        d = np.asarray(descs, np.uint8)
        if len(d) > 2:
            dist = hamming_matrix(d, d)
            p.desc = d[int(np.argmin(np.median(dist, axis=1)))].copy()
        else:
            p.desc = d[0].copy()
        self.dirty_points.add(pt_id)

    def update_normal_and_depth(self, pt_id: int) -> None:
        """Mean viewing direction and the scale-invariance distance range (UpdateNormalAndDepth)."""
        p = self.points[pt_id]
        obs = [(k, i) for k, i in p.observations.items() if k in self.keyframes]
        if not obs:
            return
        centers = np.array([self.keyframes[k].center for k, _ in obs])
        rays = p.pos[None, :] - centers
        rays /= np.maximum(np.linalg.norm(rays, axis=1, keepdims=True), 1e-12)
        n = rays.mean(axis=0)
        p.normal = n / max(np.linalg.norm(n), 1e-12)
        if p.ref_kf not in self.keyframes:
            p.ref_kf = obs[0][0]
        ref = self.keyframes[p.ref_kf]
        dist = float(np.linalg.norm(p.pos - ref.center))
        level = int(ref.octave[p.observations[p.ref_kf]])
        p.max_dist = dist * self.pyramid.scale_factors[level]
        p.min_dist = p.max_dist / self.pyramid.scale_factors[-1]
        self.dirty_points.add(pt_id)

    # ---- the same maintenance for many points at once (local mapping's point work) ------------
    def update_descriptors(self, ids) -> None:
        """update_descriptor for every id; ids not in the map are skipped."""
        self.update_points(ids, normals=False)

    def update_normals_and_depths(self, ids) -> None:
        """update_normal_and_depth for every id; ids not in the map are skipped."""
        self.update_points(ids, descriptors=False)

    def update_points(self, ids, descriptors: bool = True, normals: bool = True) -> None:
        """update_descriptor and/or update_normal_and_depth for many points, as array code with the
        same results (the same medoid and ties; normals equal to rounding). The observations are read
        once for both; ids not in the map, or without an observation in a live keyframe, are skipped
        (the per-point methods raise / return for them)."""
        pts, counts, obs_kf, obs_idx = self.observation_arrays(ids)
        if not pts:
            return
        first = np.r_[0, np.cumsum(counts)[:-1]]  # each point's first observation row
        if descriptors:
            self._set_medoid_descriptors(pts, counts, first, self.keyframe_rows(obs_kf, obs_idx, "desc"))
        if normals:
            self._set_normals_and_depths(pts, counts, first, obs_kf)
        self.dirty_points.update(p.id for p in pts)

    def observation_arrays(self, ids) -> tuple[list[MapPoint], np.ndarray, np.ndarray, np.ndarray]:
        """The points of ids with an observation in a live keyframe, and their observations in the
        point's dict order (the order the per-point methods see): (points, count per point, keyframe
        id per observation, keypoint index per observation)."""
        kfs, points = self.keyframes, self.points
        live = kfs.keys()
        pts, counts, obs_kf, obs_idx = [], [], [], []
        for pid in dict.fromkeys(int(i) for i in ids):
            p = points.get(pid)
            if p is None:
                continue
            obs = p.observations
            if live >= obs.keys():  # the usual case: every observing keyframe is in the map
                if not obs:
                    continue
                obs_kf.extend(obs)
                obs_idx.extend(obs.values())
                counts.append(len(obs))
            else:
                kept = [(k, i) for k, i in obs.items() if k in kfs]
                if not kept:
                    continue
                obs_kf.extend(k for k, _ in kept)
                obs_idx.extend(i for _, i in kept)
                counts.append(len(kept))
            pts.append(p)
        return pts, np.array(counts, np.int64), np.array(obs_kf, np.int64), np.array(obs_idx, np.int64)

    def keyframe_rows(self, obs_kf: np.ndarray, obs_idx: np.ndarray, field: str) -> np.ndarray:
        """keyframes[obs_kf[j]].<field>[obs_idx[j]] for every j: one fancy index per keyframe involved."""
        order = np.argsort(obs_kf, kind="stable")
        kf_sorted = obs_kf[order]
        starts = np.flatnonzero(np.r_[True, kf_sorted[1:] != kf_sorted[:-1]])
        ends = np.r_[starts[1:], len(order)]
        sample = getattr(self.keyframes[int(kf_sorted[0])], field)
        out = np.empty((len(order),) + sample.shape[1:], sample.dtype)
        for a, b in zip(starts.tolist(), ends.tolist()):
            rows = order[a:b]
            out[rows] = getattr(self.keyframes[int(kf_sorted[a])], field)[obs_idx[rows]]
        return out

    @staticmethod
    def _set_medoid_descriptors(pts, counts, first, desc) -> None:
        """ComputeDistinctiveDescriptors for points grouped by observation count: the descriptor with
        the least median Hamming distance to the others (np.median and the first minimum, as
        update_descriptor); with one or two observations the first one."""
        best = first.copy()
        for n in np.unique(counts[counts > 2]).tolist():
            sel = np.flatnonzero(counts == n)
            d = desc[first[sel, None] + np.arange(n)[None, :]].view(np.uint64)  # (G, n, 4)
            dist = np.bitwise_count(d[:, :, None, :] ^ d[:, None, :, :]).sum(axis=3, dtype=np.int32)
            best[sel] += np.argmin(np.median(dist, axis=2), axis=1)
        chosen = desc[best]
        for p, d in zip(pts, chosen):
            p.desc = d

    def _set_normals_and_depths(self, pts, counts, first, obs_kf) -> None:
        """UpdateNormalAndDepth for points grouped by observation count: the mean of the unit rays from
        the observing keyframes' centres, and the distance range from the reference keyframe's level."""
        kfs = self.keyframes
        centers_of = {k: kfs[k].center for k in np.unique(obs_kf).tolist()}
        centers = np.array([centers_of[k] for k in obs_kf.tolist()])
        pos = np.array([p.pos for p in pts], np.float64).reshape(-1, 3)
        rays = np.repeat(pos, counts, axis=0) - centers
        rays /= np.maximum(np.sqrt(np.einsum("ij,ij->i", rays, rays))[:, None], 1e-12)
        normal = np.empty((len(pts), 3))
        for n in np.unique(counts).tolist():
            sel = np.flatnonzero(counts == n)
            normal[sel] = rays[first[sel, None] + np.arange(n)[None, :]].mean(axis=1)
        normal /= np.maximum(np.sqrt(np.einsum("ij,ij->i", normal, normal))[:, None], 1e-12)
        ref_ids, ref_level = [], []
        for p, f in zip(pts, first.tolist()):
            if p.ref_kf not in kfs:
                p.ref_kf = int(obs_kf[f])
            ref_ids.append(p.ref_kf)
            ref_level.append(kfs[p.ref_kf].octave[p.observations[p.ref_kf]])  # ref_kf observes p
        ref_center = np.array([centers_of[k] for k in ref_ids]).reshape(-1, 3)
        ref_level = np.array(ref_level, np.int64)
        max_dist = np.linalg.norm(pos - ref_center, axis=1) * self.pyramid.scale_factors[ref_level]
        min_dist = max_dist / self.pyramid.scale_factors[-1]
        for p, nrm, hi, lo in zip(pts, normal, max_dist.tolist(), min_dist.tolist()):
            p.normal, p.max_dist, p.min_dist = nrm, hi, lo

    def point_arrays(self, ids) -> dict[str, np.ndarray]:
        """Gather the state of many points (a list or array of ids, all in the map) into arrays for
        vectorized projection and matching."""
        if self._table is not None:
            t = self._table
            t.mark_stale(self.dirty_points)
            t.mark_stale(self.removed_points)
            rows = t.rows(ids, self.points)
            return {"ids": t.ids[rows], "pos": t.pos[rows], "desc": t.desc[rows], "normal": t.normal[rows],
                    "min_dist": t.min_dist[rows], "max_dist": t.max_dist[rows]}
        pts = [self.points[int(i)] for i in ids]
        return {
            "ids": np.array([p.id for p in pts], np.int64),
            "pos": np.concatenate([p.pos for p in pts] or [np.zeros(0)]).reshape(-1, 3).astype(np.float64),
            "desc": np.concatenate([p.desc for p in pts] or [np.zeros(0, np.uint8)]).reshape(-1, 32).astype(np.uint8),
            "normal": np.concatenate([p.normal for p in pts] or [np.zeros(0)]).reshape(-1, 3).astype(np.float64),
            "min_dist": np.array([p.min_dist for p in pts], np.float64),
            "max_dist": np.array([p.max_dist for p in pts], np.float64),
        }
