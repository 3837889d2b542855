"""Loop closing on the mapper's map (ORB-SLAM2 LoopClosing: DetectLoop, ComputeSim3, CorrectLoop,
then RunGlobalBundleAdjustment).

`LoopCloser.process(map, kf_id, first_kf)` runs the stages below inline after local mapping has
handled keyframe kf_id (the sync mode). In the concurrent modes and the services,
hetslam.system.loop_thread runs the same stages (detect, compute_sim3, correct_loop) in a thread
beside local mapping, holding the mapper's map_lock, and the global BA in one more thread
(hetslam.loop.global_ba). Every change goes through Map methods and
dirty sets (poses written with dirty_kfs, points with dirty_points, merges with replace_point), so
the mapper's next MapUpdate carries the corrected keyframes and points to the tracker's replica.

1. Candidate detection: the keyframe's bag of words against the keyframe database, leaving out the
   keyframes connected to it (any shared point), with ORB-SLAM2's minimum score (the worst score
   among its covisibles), then the covisibility-consistency check of the candidates' groups (each
   with its connected keyframes) over consecutive keyframes (3 in a row).
2. Compute Sim3: for each consistent candidate, matches between the two keyframes' map points
   (ratio 0.75; see MIN_INITIAL_MATCHES for why not SearchByBoW), Horn's Sim(3) in RANSAC (>= 20
   inliers), SearchBySim3 for the points the first matching missed (hetslam.loop.sim3_search), the
   refinement on both reprojection errors over the RANSAC inliers and those (>= 20 inliers), then the
   candidate's and its neighbours' points projected with the loop Sim(3) into the keyframe (window
   10 px); the loop is accepted with >= 40 matched points.
3. Loop correction: the keyframe and its covisible keyframes are moved by the loop Sim(3) with their
   points; duplicated points are fused (the loop side's point is kept: MapPoint::Replace); the new
   covisibility links are the loop connections of the essential graph, optimized with GTSAM
   Similarity3 factors (hetslam.optimize.essential_graph), the loop keyframe fixed; map points follow
   their reference keyframe's correction.
4. A global bundle adjustment over all keyframes (first keyframe fixed), 10 LM iterations without a
   robust kernel (ORB-SLAM2's RunGlobalBundleAdjustment; hetslam.loop.global_ba): inline right after
   the correction in the sync mode; in a thread of its own otherwise, merged as ORB-SLAM2 merges it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from hetslam.camera import PinholeCamera
from hetslam.errors import DegenerateGeometryError
from hetslam.features import match_by_descriptors, search_by_projection
from hetslam.geometry import sim3_ransac
from hetslam.loop.bow_matching import NN_RATIO, TH_LOW
from hetslam.loop.consistency import ConsistentGroup, check_consistency
from hetslam.loop.database import KeyFrameDatabase
from hetslam.loop.global_ba import global_ba_problem, merge_global_ba, solve_global_ba
from hetslam.loop.sim3_refine import refine_sim3
from hetslam.loop.sim3_search import Sim3SearchSide, search_by_sim3
from hetslam.map.entities import KeypointsView, grid_of
from hetslam.map.map import Map
from hetslam.map.projection import project_points
from hetslam.optimize.essential_graph import (
    correct_points,
    essential_graph_edges,
    optimize_essential_graph,
    sim3_inverse,
    sim3_matrix,
    sim3_to_pose,
)
from hetslam.vocab import Vocabulary

MIN_KEYFRAMES = 10            # DetectLoop: no loop search in a map of fewer than 10 keyframes
KEYFRAMES_AFTER_LOOP = 10     # ... nor within 10 keyframes of the last loop
# ComputeSim3 deviates from ORB-SLAM2 in its first matching, for recall: ORB-SLAM2 takes SearchByBoW
# matches (>= 20). With our small shipped vocabulary the direct index loses about half the true
# matches across a 25-degree change of viewpoint (measured on the simulator loop: 8-13 SearchByBoW
# matches against 17-27 by brute force), so the current keyframe's map points are matched to the
# candidate's by brute force (descriptor <= TH_LOW, ratio 0.75, rotation check; a few hundred points
# a side). The Sim(3) needs ORB-SLAM2's 20 RANSAC / refinement inliers: with 10 (tried on the
# simulator loop, whose revisit overlaps only at the image edge) a loop was accepted whose Sim(3)
# was 10 degrees off the true relative pose, an ill-conditioned fit to points in a narrow region.
MIN_INITIAL_MATCHES = 20      # candidates with fewer descriptor matches are discarded
MIN_SIM3_INLIERS = 20         # Sim3Solver(0.99, 20, 300) and OptimizeSim3 >= 20
MIN_LOOP_MATCHES = 40         # total matched points after the projection search (ORB-SLAM2)
PROJECTION_WINDOW = 10.0      # SearchByProjection(pKF, Scw, loop points, matched, 10)
FUSE_WINDOW = 4.0             # SearchAndFuse: Fuse(pKF, Scw, loop points, 4)
LOOP_EDGE_MIN_WEIGHT = 100    # OptimizeEssentialGraph: loop connections need 100 shared points (but cur-loop)
GLOBAL_BA_ITERATIONS = 10     # RunGlobalBundleAdjustment(10)

TIMING_BLOCKS = ("candidate_detection", "compute_sim3", "loop_correction", "global_ba")


def point_matches(kf1, kf2, valid1: np.ndarray, valid2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Keypoint matches (i1, i2) between the map-point keypoints of two keyframes: nearest descriptor
    <= TH_LOW, ratio NN_RATIO, rotation-consistent, each keypoint of kf2 used once."""
    a, b = np.flatnonzero(valid1), np.flatnonzero(valid2)
    if len(a) == 0 or len(b) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    idx, _ = match_by_descriptors(kf1.desc[a], kf2.desc[b], th=TH_LOW, nn_ratio=NN_RATIO, angle_a=kf1.angle[a],
                                  angle_b=kf2.angle[b])
    ok = idx >= 0
    return a[ok], b[idx[ok]]


@dataclass
class LoopClosure:
    """One accepted loop: keyframe kf closed onto loop_kf with Sim(3) scale `scale` and `matches` points."""

    kf: int
    loop_kf: int
    frame_index: int
    loop_frame_index: int
    matches: int
    sim3_inliers: int
    scale: float
    fused: int
    loop_edges: int
    essential_graph_error: tuple[float, float]
    global_ba: bool


@dataclass
class _Candidate:
    kf: int
    S_cw: np.ndarray        # corrected Sim(3) world -> current camera
    matched: np.ndarray     # (N,) loop point id per keypoint of the current keyframe, -1 none
    loop_points: list[int]
    inliers: int
    scale: float


def _in_camera(kf, X: np.ndarray) -> np.ndarray:
    """(K,3) world points X in keyframe kf's camera coordinates."""
    return X @ kf.T_cw[:3, :3].T + kf.T_cw[:3, 3]


@dataclass
class LoopCloser:
    camera: PinholeCamera
    vocab: Vocabulary
    global_ba: bool = True
    global_ba_iterations: int = GLOBAL_BA_ITERATIONS
    min_sim3_inliers: int = MIN_SIM3_INLIERS
    seed: int = 0
    timings: list[dict[str, float]] = field(default_factory=list)
    loops: list[LoopClosure] = field(default_factory=list)
    loop_edges: set[tuple[int, int]] = field(default_factory=set)

    def __post_init__(self) -> None:
        self.db = KeyFrameDatabase()
        self._feat: dict[int, dict[int, list[int]]] = {}
        self._groups: list[ConsistentGroup] = []
        self._map_ref: Map | None = None
        self._since_loop = 0

    # ---- state ---------------------------------------------------------------------------------
    def adopt(self, the_map: Map, loop_edges=()) -> None:
        """Continue on a loaded map: its earlier loop edges stay in the essential graph."""
        self._reset(the_map)
        self.loop_edges = {(int(a), int(b)) for a, b in loop_edges}

    def _reset(self, the_map: Map) -> None:
        self.db.clear()
        self._feat.clear()
        self._groups = []
        self._map_ref = the_map
        self._since_loop = 0
        self.loop_edges = set()

    def _sync(self, the_map: Map, current: int) -> None:
        """The database holds the map's keyframes: culled ones leave, missing ones (a loaded map) enter."""
        if the_map is not self._map_ref:
            self._reset(the_map)
        for k in [k for k in self._feat if k not in the_map.keyframes]:
            self.db.erase(k)
            del self._feat[k]
        self.loop_edges = {e for e in self.loop_edges if e[0] in the_map.keyframes and e[1] in the_map.keyframes}
        for k, kf in the_map.keyframes.items():
            if k not in self._feat and k != current:
                self._add(k, kf)

    def _add(self, k, kf) -> None:
        bow, feat = self.vocab.transform(kf.desc)
        self.db.add(k, bow)
        self._feat[k] = feat

    # ---- per keyframe --------------------------------------------------------------------------
    def process(self, the_map: Map, kf_id: int, first_kf: int) -> bool:
        """Look for a loop at keyframe kf_id and close it, global BA included, all in the caller's
        thread (the sync mode; hetslam.system.loop_thread runs the same stages beside local mapping).
        Returns True when the map was changed."""
        timing: dict[str, float] = {}
        accepted = self.detect(the_map, kf_id, timing)
        changed = False
        if accepted:
            cand = self.compute_sim3(the_map, kf_id, accepted, timing)
            if cand is not None:
                record = self.correct_loop(the_map, kf_id, cand, timing)
                if self.global_ba and first_kf in the_map.keyframes:
                    t3 = time.perf_counter()
                    problem = global_ba_problem(the_map, {first_kf})
                    if problem is not None:  # the loop thread's three steps, with nothing added between them
                        result = solve_global_ba(problem, self.camera, self.global_ba_iterations)
                        merge_global_ba(the_map, problem, result)
                        record.global_ba = True
                    timing["global_ba"] = (time.perf_counter() - t3) * 1e3
                changed = True
        self.record_timing(timing)
        return changed

    def record_timing(self, timing: dict[str, float]) -> None:
        """Close one keyframe's timing row: the three blocks of the paper's row make the total (the
        global BA, a thread of its own in ORB-SLAM2, is apart; so is the keyframe's bag of words,
        which ORB-SLAM2 computes in tracking and local mapping, not in DetectLoop)."""
        timing["loop_closing_total"] = sum(timing.get(k, 0.0) for k in TIMING_BLOCKS[:3])
        self.timings.append(timing)

    def keyframe_bow(self, the_map: Map, kf_id: int, timing: dict[str, float]):
        """(bow, feature vector) of keyframe kf_id (a pure function of its descriptors: the loop thread
        computes it without holding the map)."""
        t0 = time.perf_counter()
        out = self.vocab.transform(the_map.keyframes[kf_id].desc)
        timing["keyframe_bow"] = (time.perf_counter() - t0) * 1e3
        return out

    def detect(self, the_map: Map, kf_id: int, timing: dict[str, float], bow_feat=None) -> list[int]:
        """ORB-SLAM2 DetectLoop: the database query and the consistency check; the keyframe enters the
        database. Returns the candidates to try in ComputeSim3 (consistent over 3 keyframes)."""
        bow, feat = bow_feat if bow_feat is not None else self.keyframe_bow(the_map, kf_id, timing)
        t0 = time.perf_counter()
        self._sync(the_map, kf_id)
        if kf_id in self.db:  # already synced in (e.g. a keyframe of a loaded map): not its own candidate
            self.db.erase(kf_id)
        accepted = self._detect(the_map, kf_id, bow)
        self.db.add(kf_id, bow)
        self._feat[kf_id] = feat
        self._since_loop += 1
        timing["candidate_detection"] = (time.perf_counter() - t0) * 1e3
        return accepted

    def compute_sim3(self, the_map: Map, kf_id: int, accepted: list[int], timing: dict[str, float]):
        t0 = time.perf_counter()
        cand = self._compute_sim3(the_map, kf_id, accepted)
        timing["compute_sim3"] = (time.perf_counter() - t0) * 1e3
        return cand

    def correct_loop(self, the_map: Map, kf_id: int, cand, timing: dict[str, float]) -> LoopClosure:
        """CorrectLoop (the caller has local mapping stopped); the loop is recorded, the consistency
        state cleared and the 10-keyframe pause after a loop starts."""
        t0 = time.perf_counter()
        record = self._correct_loop(the_map, kf_id, cand)
        timing["loop_correction"] = (time.perf_counter() - t0) * 1e3
        self.loops.append(record)
        self._groups = []
        self._since_loop = 0
        return record

    # ---- 1. candidates -------------------------------------------------------------------------
    def _detect(self, the_map: Map, kf_id: int, bow) -> list[int]:
        """ORB-SLAM2 DetectLoop. Its keyframe sets: minScore over GetVectorCovisibleKeyFrames (the
        covisibles of >= 15 shared points, best_covisibles), candidates not in GetConnectedKeyFrames
        and candidate groups of GetConnectedKeyFrames (every keyframe sharing a point: covisibility)."""
        if len(the_map.keyframes) < MIN_KEYFRAMES or (self.loops and self._since_loop < KEYFRAMES_AFTER_LOOP):
            return []
        query = self.db.query(bow)
        min_score = self.db.loop_min_score(query, the_map.best_covisibles(kf_id))
        cands = self.db.detect_loop_candidates(kf_id, bow, list(the_map.covisibility(kf_id)), min_score,
                                               lambda k: the_map.best_covisibles(k, 10), query=query)
        if not cands:
            self._groups = []
            return []
        accepted, self._groups = check_consistency([(c, list(the_map.covisibility(c))) for c in cands], self._groups)
        return accepted

    # ---- 2. Sim(3) -----------------------------------------------------------------------------
    def _compute_sim3(self, the_map: Map, kf_id: int, candidates: list[int]) -> _Candidate | None:
        kf = the_map.keyframes[kf_id]
        K = self.camera.K
        s2 = the_map.pyramid.level_sigma2
        has1 = np.array([int(p) in the_map.points for p in kf.point_ids], bool)
        for c in candidates:
            ckf = the_map.keyframes.get(c)
            if ckf is None:
                continue
            has2 = np.array([int(p) in the_map.points for p in ckf.point_ids], bool)
            i1, i2 = point_matches(kf, ckf, has1, has2)
            if len(i1) < min(MIN_INITIAL_MATCHES, self.min_sim3_inliers):
                continue
            P1, P2 = self._camera_points(the_map, kf, i1), self._camera_points(the_map, ckf, i2)
            sig1, sig2 = s2[kf.octave[i1]], s2[ckf.octave[i2]]
            try:
                ransac = sim3_ransac(P1, P2, kf.uvu[i1], ckf.uvu[i2], K, K, sig1, sig2, fix_scale=False,
                                     iterations=300, min_inliers=self.min_sim3_inliers, seed=self.seed + len(self.timings))
                if ransac is None:
                    continue
                # ORB-SLAM2: the RANSAC inliers, plus the points SearchBySim3 finds under the RANSAC
                # Sim(3) (window 7.5 x scale, both ways), go to OptimizeSim3 (chi2 10, >= 20 inliers)
                q = ransac.inliers
                a1, a2 = i1[q], i2[q]
                m1, m2 = np.zeros(kf.n, bool), np.zeros(ckf.n, bool)
                m1[a1], m2[a2] = True, True
                n1, n2 = search_by_sim3(self._side(the_map, kf, has1), self._side(the_map, ckf, has2), ransac.s,
                                        ransac.R, ransac.t, self.camera, the_map.pyramid.scale_factors, m1, m2)
                a1, a2 = np.concatenate([a1, n1]), np.concatenate([a2, n2])
                Q1 = self._camera_points(the_map, kf, a1)
                Q2 = self._camera_points(the_map, ckf, a2)
                ref = refine_sim3(ransac.s, ransac.R, ransac.t, Q1, Q2, kf.uvu[a1], ckf.uvu[a2], K, K,
                                  s2[kf.octave[a1]], s2[ckf.octave[a2]])
            except DegenerateGeometryError:
                continue
            if ref.n_inliers < self.min_sim3_inliers:
                continue
            # P2 ~ s R P1 + t takes the current camera to the candidate's: S_mc; the loop pose is S_cm S_mw.
            S_cw = sim3_inverse(sim3_matrix(ref.s, ref.R, ref.t)) @ ckf.T_cw
            matched = np.full(kf.n, -1, np.int64)
            matched[a1[ref.inliers]] = ckf.point_ids[a2[ref.inliers]]
            loop_points = self._loop_points(the_map, c)
            self._match_by_projection(the_map, kf, S_cw, loop_points, matched)
            n = int((matched >= 0).sum())
            if n >= MIN_LOOP_MATCHES:
                return _Candidate(c, S_cw, matched, loop_points, ref.n_inliers, ref.s)
        return None

    @staticmethod
    def _camera_points(the_map: Map, kf, kp: np.ndarray) -> np.ndarray:
        """(K,3) the map points at keypoints kp of keyframe kf, in its camera coordinates."""
        return _in_camera(kf, the_map.point_arrays(kf.point_ids[kp])["pos"])

    def _side(self, the_map: Map, kf, has: np.ndarray) -> Sim3SearchSide:
        """A keyframe's map points as SearchBySim3 takes them."""
        kp = np.flatnonzero(has)
        arr = the_map.point_arrays(kf.point_ids[kp])
        return Sim3SearchSide(kp, _in_camera(kf, arr["pos"]), arr["desc"], arr["min_dist"], arr["max_dist"], KeypointsView(kf),
                              grid_of(kf, self.camera.image_bounds()))

    @staticmethod
    def _loop_points(the_map: Map, loop_kf: int) -> list[int]:
        """Map points of the loop keyframe and its covisible keyframes (mvpLoopMapPoints)."""
        seen: dict[int, None] = {}
        for k in [loop_kf] + the_map.best_covisibles(loop_kf):
            for p in the_map.keyframes[k].tracked_points():
                if int(p) in the_map.points:
                    seen[int(p)] = None
        return list(seen)

    def _project(self, the_map: Map, ids: list[int], T_cw: np.ndarray):
        arr = the_map.point_arrays(ids)
        proj = project_points(arr["pos"], T_cw, self.camera, the_map.pyramid, arr["normal"], arr["min_dist"],
                              arr["max_dist"])
        return arr, proj

    def _match_by_projection(self, the_map: Map, kf, S_cw: np.ndarray, loop_points: list[int],
                             matched: np.ndarray) -> None:
        """ORBmatcher::SearchByProjection(pKF, Scw, points, matched, 10): loop points not matched yet
        onto free keypoints of the keyframe, best distance <= TH_LOW."""
        already = set(int(p) for p in matched[matched >= 0])
        ids = [p for p in loop_points if p not in already]
        if not ids:
            return
        arr, proj = self._project(the_map, ids, sim3_to_pose(S_cw))
        vis = np.flatnonzero(proj.visible)
        if len(vis) == 0:
            return
        level = proj.level[vis]
        m, _ = search_by_projection(proj.uv[vis], PROJECTION_WINDOW * the_map.pyramid.scale_factors[level], level - 1,
                                    level + 1, arr["desc"][vis], KeypointsView(kf), matched >= 0, th=TH_LOW,
                                    grid=grid_of(kf, self.camera.image_bounds()))
        ok = m >= 0
        matched[m[ok]] = arr["ids"][vis[ok]]

    # ---- 3. correction -------------------------------------------------------------------------
    def _correct_loop(self, the_map: Map, kf_id: int, cand: _Candidate) -> LoopClosure:
        kf = the_map.keyframes[kf_id]
        connected = [kf_id] + [k for k in the_map.best_covisibles(kf_id) if k != kf_id]
        T_wc = np.linalg.inv(kf.T_cw)
        before = {k: kf_.T_cw.copy() for k, kf_ in the_map.keyframes.items()}
        corrected = {k: (the_map.keyframes[k].T_cw @ T_wc) @ cand.S_cw for k in connected}
        corrected[kf_id] = cand.S_cw

        # move the points seen by the connected keyframes with them (each point once) and the keyframes
        corrected_by: dict[int, int] = {}
        for k in connected:
            M = sim3_inverse(corrected[k]) @ before[k]
            for pid in the_map.keyframes[k].tracked_points():
                pid = int(pid)
                if pid in corrected_by or pid not in the_map.points:
                    continue
                p = the_map.points[pid]
                p.pos = M[:3, :3] @ p.pos + M[:3, 3]
                corrected_by[pid] = k
        for k in connected:
            the_map.keyframes[k].T_cw = sim3_to_pose(corrected[k])
            the_map.dirty_kfs.add(k)
        for pid in corrected_by:
            if pid in the_map.points:
                the_map.update_normal_and_depth(pid)
        previous = {k: set(the_map.best_covisibles(k)) for k in connected}

        # loop fusion: the keyframe's matched loop points, then the loop points into every connected keyframe
        fused = 0
        for idx in np.flatnonzero(cand.matched >= 0):
            loop_pid = the_map.resolve(int(cand.matched[idx]))
            if loop_pid < 0:
                continue
            fused += self._fuse_one(the_map, kf_id, int(idx), loop_pid)
        for k in connected:
            fused += self._search_and_fuse(the_map, k, corrected[k], cand.loop_points)

        # loop connections: links the fusion created, beyond each keyframe's earlier neighbours
        conn_set = set(connected)
        new_links: list[tuple[int, int]] = []
        for k in connected:
            if k not in the_map.keyframes:
                continue
            weights = the_map.covisibility(k)
            for j in set(the_map.best_covisibles(k)) - previous[k] - conn_set:
                if weights.get(j, 0) >= LOOP_EDGE_MIN_WEIGHT or {k, j} == {kf_id, cand.kf}:
                    new_links.append((k, j))
        if not any({a, b} == {kf_id, cand.kf} for a, b in new_links):
            new_links.append((kf_id, cand.kf))

        alive = set(the_map.keyframes)
        poses = {k: before[k] for k in alive}
        parents = {k: p for k, p in the_map.parent.items() if k in alive and p in alive}
        covis = {k: the_map.covisibility(k) for k in alive}
        edges = essential_graph_edges(parents, covis, sorted(self.loop_edges), skip=new_links)
        result = optimize_essential_graph(poses, edges, fixed={cand.kf},
                                          corrected={k: S for k, S in corrected.items() if k in alive},
                                          loop_edges=new_links)
        for k, T in result.poses.items():
            the_map.keyframes[k].T_cw = np.asarray(T, float)
            the_map.dirty_kfs.add(k)
        ids = list(the_map.points)
        refs = []
        for pid in ids:
            p = the_map.points[pid]
            r = corrected_by.get(pid, p.ref_kf)
            if r not in alive:
                r = next((k for k in p.observations if k in alive), None)
            refs.append(-1 if r is None else r)
        refs = np.array(refs, np.int64)
        keep = refs >= 0
        if keep.any():
            pos = np.array([the_map.points[pid].pos for pid in ids])
            new_pos = correct_points(pos[keep], refs[keep], result.initial, result.sim3)
            for pid, x in zip(np.array(ids)[keep], new_pos):
                the_map.points[int(pid)].pos = x
        for pid in ids:
            if pid in the_map.points:
                the_map.update_normal_and_depth(pid)
        self.loop_edges.add((kf_id, cand.kf))
        return LoopClosure(kf_id, cand.kf, kf.frame_index, the_map.keyframes[cand.kf].frame_index,
                           int((cand.matched >= 0).sum()), cand.inliers, float(cand.scale), fused, len(new_links),
                           (result.initial_error, result.final_error), False)

    @staticmethod
    def _fuse_one(the_map: Map, kf_id: int, idx: int, loop_pid: int) -> int:
        """Keypoint idx of kf_id takes loop point loop_pid: a point already there is replaced by it."""
        kf = the_map.keyframes[kf_id]
        cur = int(kf.point_ids[idx])
        if cur >= 0 and cur in the_map.points:
            if cur == loop_pid:
                return 0
            the_map.replace_point(cur, loop_pid)
            return 1
        if kf_id in the_map.points[loop_pid].observations:
            return 0
        the_map.add_observation(loop_pid, kf_id, idx)
        the_map.update_descriptor(loop_pid)
        return 1

    def _search_and_fuse(self, the_map: Map, k: int, S_kw: np.ndarray, loop_points: list[int]) -> int:
        """ORBmatcher::Fuse(pKF, Scw, points, 4): project the loop points with the corrected pose and
        merge them with the keyframe's points at the matched keypoints."""
        kf = the_map.keyframes.get(k)
        if kf is None:
            return 0
        ids = []
        for p in loop_points:
            r = the_map.resolve(p)
            if r >= 0 and k not in the_map.points[r].observations:
                ids.append(r)
        ids = list(dict.fromkeys(ids))
        if not ids:
            return 0
        arr, proj = self._project(the_map, ids, sim3_to_pose(S_kw))
        vis = np.flatnonzero(proj.visible)
        if len(vis) == 0:
            return 0
        level = proj.level[vis]
        m, _ = search_by_projection(proj.uv[vis], FUSE_WINDOW * the_map.pyramid.scale_factors[level], level - 1, level,
                                    arr["desc"][vis], KeypointsView(kf), None, th=TH_LOW,
                                    grid=grid_of(kf, self.camera.image_bounds()))
        n = 0
        for j in np.flatnonzero(m >= 0):
            pid = the_map.resolve(int(arr["ids"][vis[j]]))
            if pid < 0 or k in the_map.points[pid].observations:
                continue
            n += self._fuse_one(the_map, k, int(m[j]), pid)
        return n


__all__ = ["LoopCloser", "LoopClosure", "TIMING_BLOCKS"]
