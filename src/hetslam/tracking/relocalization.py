"""Relocalization of a lost tracker against its map replica (ORB-SLAM2 Tracking::Relocalization).

For a frame that could not be tracked: the keyframe database proposes keyframes by bag of words;
for each candidate (best first) descriptors are matched through the direct index (SearchByBoW,
ratio 0.75, rotation check), a pose is found by EPnP inside RANSAC, refined by pose optimization,
and a guided projection search of the candidate's map points adds matches (window 10 px, then
3 px); the frame is relocalized with at least 50 inliers.

The database follows the replica lazily: a keyframe's bag of words is computed once, the first time
a relocalization needs it, and keyframes the mapper culled are dropped then. A tracker reset (a new
Map object) starts an empty database.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hetslam.errors import DegenerateGeometryError
from hetslam.features import search_by_projection
from hetslam.geometry import solve_pnp_ransac
from hetslam.loop.bow_matching import search_by_bow
from hetslam.loop.database import KeyFrameDatabase
from hetslam.map.entities import KeypointsView, grid_of
from hetslam.map.projection import project_points
from hetslam.optimize import optimize_pose
from hetslam.vocab import Vocabulary

MIN_BOW_MATCHES = 15     # candidates with fewer SearchByBoW matches are discarded
MIN_POSE_INLIERS = 10    # after the first pose optimization
MIN_RELOC_INLIERS = 50   # ORB-SLAM2 accepts a relocalization with 50 inliers
BOW_RATIO = 0.75         # ORBmatcher(0.75, true)
WIDE_WINDOW, WIDE_TH = 10.0, 100    # SearchByProjection(frame, kf, found, 10, 100)
NARROW_WINDOW, NARROW_TH = 3.0, 64  # SearchByProjection(frame, kf, found, 3, 64)
MAX_CANDIDATES = 10      # a bound on the work per lost frame


@dataclass
class RelocalizationAttempt:
    frame_index: int
    ok: bool
    candidates: int
    keyframe: int = -1     # the candidate that relocalized the frame
    inliers: int = 0
    reason: str = ""


@dataclass
class Relocalizer:
    """The Tracker's `relocalize(tracker, frame) -> bool` hook. On success frame.T_cw is set and
    frame.point_ids hold the inlier matches (outliers -1)."""

    vocab: Vocabulary
    min_inliers: int = MIN_RELOC_INLIERS
    max_candidates: int = MAX_CANDIDATES
    seed: int = 0
    attempts: list[RelocalizationAttempt] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.db = KeyFrameDatabase()
        self._feat: dict[int, dict[int, list[int]]] = {}
        self._map_ref = None

    # ---- the database follows the replica ----------------------------------------------------
    def sync(self, the_map) -> None:
        """Add the map's keyframes the database lacks, drop those the map no longer has."""
        if the_map is not self._map_ref:
            self.db.clear()
            self._feat.clear()
            self._map_ref = the_map
        for kf_id in [k for k in self._feat if k not in the_map.keyframes]:
            self.db.erase(kf_id)
            del self._feat[kf_id]
        for kf_id, kf in the_map.keyframes.items():
            if kf_id not in self._feat:
                bow, feat = self.vocab.transform(kf.desc)
                self.db.add(kf_id, bow)
                self._feat[kf_id] = feat

    # ---- the hook ----------------------------------------------------------------------------
    def __call__(self, tracker, frame) -> bool:
        att = self.relocalize(tracker.map, tracker.camera, tracker.pyramid, frame)
        self.attempts.append(att)
        return att.ok

    def relocalize(self, the_map, camera, pyramid, frame) -> RelocalizationAttempt:
        self.sync(the_map)
        bow, feat = self.vocab.transform(frame.desc)
        candidates = self.db.detect_relocalization_candidates(bow, lambda k: the_map.best_covisibles(k, 10))
        candidates = candidates[: self.max_candidates]
        best_reason = "no keyframe shares enough words with the frame"
        best_n = 0
        for kf_id in candidates:
            n, why = self._try_candidate(the_map, camera, pyramid, frame, kf_id, feat)
            if n >= self.min_inliers:
                return RelocalizationAttempt(frame.index, True, len(candidates), kf_id, n)
            if n >= best_n:
                best_n, best_reason = n, f"best candidate keyframe {kf_id}: {why}"
        frame.T_cw = None
        frame.point_ids[:] = -1
        frame.outlier[:] = False
        return RelocalizationAttempt(frame.index, False, len(candidates), -1, best_n, best_reason)

    def _try_candidate(self, the_map, camera, pyramid, frame, kf_id, feat) -> tuple[int, str]:
        kf = the_map.keyframes[kf_id]
        valid = np.array([int(p) >= 0 and int(p) in the_map.points for p in kf.point_ids], bool)
        i_kf, i_fr = search_by_bow(kf.desc, self._feat[kf_id], frame.desc, feat, nn_ratio=BOW_RATIO,
                                   angles1=kf.angle, angles2=frame.angle, valid1=valid)
        if len(i_kf) < MIN_BOW_MATCHES:
            return 0, f"too few bag-of-words matches ({len(i_kf)} < {MIN_BOW_MATCHES})"
        pids = kf.point_ids[i_kf]
        pos = np.array([the_map.points[int(p)].pos for p in pids])
        try:
            T, inl = solve_pnp_ransac(pos, frame.uvu[i_fr], camera.K, seed=self.seed + frame.index,
                                      min_inliers=MIN_POSE_INLIERS)
        except DegenerateGeometryError as exc:
            return 0, f"EPnP RANSAC failed on {len(i_kf)} matches ({exc})"
        frame.T_cw = T
        frame.point_ids[:] = -1
        frame.outlier[:] = False
        frame.point_ids[i_fr[inl]] = pids[inl]
        n_good = self._optimize(the_map, pyramid, camera, frame)
        if n_good < MIN_POSE_INLIERS:
            return n_good, f"too few inliers after pose optimization ({n_good} < {MIN_POSE_INLIERS})"
        if n_good < self.min_inliers:
            extra = self._guided_search(the_map, camera, pyramid, frame, kf, WIDE_WINDOW, WIDE_TH)
            if n_good + extra >= self.min_inliers:
                n_good = self._optimize(the_map, pyramid, camera, frame)
                if 30 < n_good < self.min_inliers:  # a narrower search around the better pose
                    extra = self._guided_search(the_map, camera, pyramid, frame, kf, NARROW_WINDOW, NARROW_TH)
                    if n_good + extra >= self.min_inliers:
                        n_good = self._optimize(the_map, pyramid, camera, frame)
        if n_good < self.min_inliers:
            return n_good, f"too few inliers ({n_good} < {self.min_inliers})"
        return n_good, ""

    @staticmethod
    def _optimize(the_map, pyramid, camera, frame) -> int:
        """Pose optimization on the frame's matches; outliers lose their point (as ORB-SLAM2 does here)."""
        idx = np.flatnonzero(frame.point_ids >= 0)
        if len(idx) < 3:
            return 0
        pos = np.array([the_map.points[int(p)].pos for p in frame.point_ids[idx]])
        T, outlier, n_in = optimize_pose(frame.T_cw, pos, frame.uvu[idx], pyramid.inv_level_sigma2[frame.octave[idx]],
                                         camera.K)
        frame.T_cw = T
        frame.point_ids[idx[outlier]] = -1
        return int(n_in)

    @staticmethod
    def _guided_search(the_map, camera, pyramid, frame, kf, window, th) -> int:
        """Project the candidate keyframe's map points not yet matched and match them by descriptor
        (ORB-SLAM2 SearchByProjection(Frame, KeyFrame, found, th, ORBdist), rotation check on)."""
        found = set(int(p) for p in frame.point_ids[frame.point_ids >= 0])
        idx = np.array([i for i in np.flatnonzero(kf.point_ids >= 0)
                        if int(kf.point_ids[i]) in the_map.points and int(kf.point_ids[i]) not in found], np.int64)
        if len(idx) == 0:
            return 0
        arr = the_map.point_arrays([int(p) for p in kf.point_ids[idx]])
        proj = project_points(arr["pos"], frame.T_cw, camera, pyramid, None, arr["min_dist"], arr["max_dist"])
        vis = np.flatnonzero(proj.visible)
        if len(vis) == 0:
            return 0
        level = proj.level[vis]
        match, _ = search_by_projection(
            proj.uv[vis], window * pyramid.scale_factors[level], level - 1, level + 1, arr["desc"][vis],
            KeypointsView(frame), frame.point_ids >= 0, th=th, query_angle=kf.angle[idx[vis]],
            grid=grid_of(frame, camera.image_bounds()))
        ok = match >= 0
        frame.point_ids[match[ok]] = arr["ids"][vis[ok]]
        return int(ok.sum())
