"""The tracking state machine (ORB-SLAM2 Tracking, monocular): frames in, poses and keyframes out.

No threads and no transport of its own: `track()` takes one image, `on_map_update()` takes the
mapper's changes, and new keyframes / the initial map leave through the `emit` callback.
"""

from __future__ import annotations

import logging
import time
from collections import Counter, defaultdict
from dataclasses import dataclass
from itertools import chain
from typing import Callable

import cv2
import numpy as np

from hetslam.camera import PinholeCamera
from hetslam.errors import HetslamError
from hetslam.features import match_by_descriptors, search_by_projection, search_for_initialization
from hetslam.geometry.poses import scale_motion
from hetslam.initializer import initialize
from hetslam.map import TRACKER, IdAllocator, InitialMap, Map, MapUpdate, NewKeyFrame, ResetMap, ScalePyramid
from hetslam.map.entities import KeypointsView, grid_of
from hetslam.optimize import optimize_pose
from hetslam.tracking.extraction import JobExtractor, choose_orb_backend, ransac_target
from hetslam.tracking.frame import Frame
from hetslam.tracking.id_sets import IdTally, not_in_sorted, sorted_unique
from hetslam.tracking.initial_map import InitialMapError, build_initial_map, keyframe_from_frame
from hetslam.map.projection import project_points
from hetslam.tracking.state import TrackingState, TrackResult

log = logging.getLogger("hetslam.tracking")

TH_HIGH = 100
TH_LOW = 50


# keyframe insertion while local mapping is busy (NeedNewKeyFrame's c1c and KeyframesInQueue() < 3)
WEAK_TRACKING_RATIO = 0.25
MAX_QUEUED_KEYFRAMES = 3


@dataclass
class TrackerConfig:
    n_features: int = 2000
    scale_factor: float = 1.2
    n_levels: int = 8
    ini_th_fast: int = 20
    min_th_fast: int = 7
    fps: float = 30.0
    init_min_keypoints: int = 100
    init_min_matches: int = 100
    init_window: int = 100
    init_min_shift_px: float = 1.0  # below this median feature motion the two views cannot initialize
    init_seed: int = 0
    init_iterations: int = 200
    motion_model_th: float = 15.0  # ORB-SLAM2 monocular search radius for the motion model
    local_map_th: float = 1.0
    min_inliers_local_map: int = 30
    max_local_keyframes: int = 80
    reset_if_lost_with_keyframes: int = 5  # ORB-SLAM2 resets a young map that loses tracking
    localize_only: bool = False  # track against the map without inserting keyframes (ORB-SLAM2's localization mode)
    # OpenCV's thread pool for this process (cv2.setNumThreads; None leaves it alone). Tracking shares
    # two cores with the mapper: extraction's small parallel loops (pyramid, blur) lost more to the pool
    # fighting the mapper for the cores than they gained (KITTI, offline mode: ORB extraction median
    # 112 -> 84 ms with both versions started together on a loaded 2-core box; no change in sync mode).
    opencv_threads: int | None = 1
    # where ORB extraction runs (tracking/extraction.py): auto | numpy | opencl | cuda
    accel: str = "auto"


class Tracker:
    def __init__(
        self,
        camera: PinholeCamera,
        config: TrackerConfig,
        emit: Callable[[object], None],
        run: str = "default",
        run_job: Callable | None = None,
        mapper_idle: Callable[[], bool] = lambda: True,
        relocalize: Callable[["Tracker", Frame], bool] | None = None,
        wait_for_mapper: Callable[[], None] | None = None,
        interrupt_mapper: Callable[[], None] = lambda: None,
        mapper_backlog: Callable[[], int] = lambda: 0,
    ) -> None:
        self.camera = camera
        self.cfg = config
        if config.opencv_threads is not None:
            cv2.setNumThreads(int(config.opencv_threads))
        self.emit = emit
        self.run = run
        self.run_job = run_job
        self.mapper_idle = mapper_idle
        self.relocalize = relocalize
        # Offline runs pass a wait: a needed keyframe waits for a busy mapper instead of being skipped
        self.wait_for_mapper = wait_for_mapper
        # ORB-SLAM2's InterruptBA (a keyframe is wanted while local mapping is busy) and
        # KeyframesInQueue (keyframes sent, not yet processed)
        self.interrupt_mapper = interrupt_mapper
        self.mapper_backlog = mapper_backlog
        self.pyramid = ScalePyramid(config.scale_factor, config.n_levels)
        orb = (config.n_features, config.scale_factor, config.n_levels, config.ini_th_fast, config.min_th_fast)
        self.orb_choice = choose_orb_backend(config.accel, orb, camera.width, camera.height)
        self.extractor = JobExtractor(self.orb_choice, orb, run_job)
        # ORB-SLAM2 initializes with twice the features for a denser first map
        self.init_extractor = JobExtractor(self.orb_choice, (2 * config.n_features, *orb[1:]), run_job)
        log.info("orb_extract on %s%s: %s", self.orb_choice.backend,
                 f" ({self.orb_choice.device})" if self.orb_choice.device else "", self.orb_choice.why)
        self.kf_ids = IdAllocator(TRACKER)
        self.point_ids = IdAllocator(TRACKER)
        self.reset()

    # ---- lifecycle ---------------------------------------------------------------------------
    def reset(self) -> None:
        self.map = Map(self.pyramid, self.run)
        self.map.enable_point_table()  # the local map gathers thousands of points per frame
        self.state = TrackingState.NOT_INITIALIZED
        self.reason = "waiting for the first frame"
        self.init_ref: Frame | None = None
        self.prev_matched: np.ndarray | None = None
        self.last: Frame | None = None
        self.velocity: np.ndarray | None = None
        self.ref_kf = -1
        self.last_kf_frame = -1
        self.last_reloc_frame = -10**9
        self.pending_updates: list[MapUpdate] = []
        self.last_init: tuple[int, int] | None = None
        # point ids seen in the frustum / matched, one array per tracked frame since the last keyframe;
        # counted when a keyframe goes out (the mapper's culling needs them, ORB-SLAM2 IncreaseVisible/Found)
        self.visible_ids = IdTally()
        self.found_ids = IdTally()

    def adopt_map(self, the_map: Map) -> None:
        """Track against an existing map (a loaded one): start LOST, so the first frames relocalize."""
        self.reset()
        self.map = the_map
        self.map.enable_point_table()
        self.state, self.reason = TrackingState.LOST, "localizing in a loaded map: not relocalized yet"
        if the_map.keyframes:
            self.ref_kf = max(the_map.keyframes)
        # new ids must not collide with the loaded ones
        for alloc, ids in ((self.kf_ids, the_map.keyframes), (self.point_ids, the_map.points)):
            alloc.skip_past(ids)

    def on_map_update(self, upd: MapUpdate) -> None:
        self.pending_updates.append(upd)

    def _apply_updates(self) -> None:
        if not self.pending_updates:
            return
        for upd in self.pending_updates:
            self.map.apply_update(upd)
        self.pending_updates.clear()
        # Re-read the points the mapper changed into the replica's point table now, as part of replaying
        # its update: otherwise the frame's first gather (the motion-model search) pays for it.
        self.map.point_arrays(np.zeros(0, np.int64))

    # ---- per frame ---------------------------------------------------------------------------
    def track(self, index: int, timestamp: float, image: np.ndarray) -> TrackResult:
        t0 = time.perf_counter()
        self._waited = 0.0  # time spent waiting for a busy mapper: not tracking work
        self._apply_updates()
        ta = time.perf_counter()
        initializing = self.state in (TrackingState.NOT_INITIALIZED, TrackingState.INITIALIZING)
        frame = self._make_frame(index, timestamp, image, self.init_extractor if initializing else self.extractor)
        t1 = time.perf_counter()
        new_kf = -1
        if initializing:
            self._initialize(frame)
            t2 = t3 = time.perf_counter()
        else:
            ok, why = self._track_pose(frame)
            t2 = time.perf_counter()
            if ok:
                ok, why = self._track_local_map(frame)
            if ok:
                self._update_motion(frame)
                if not self.cfg.localize_only and self._need_new_keyframe(frame):
                    new_kf = self._create_keyframe(frame)
                self.state, self.reason = TrackingState.OK, ""
            else:
                self._on_lost(frame, why)
            t3 = time.perf_counter() - self._waited
        self.last = frame
        ok = frame.T_cw is not None and self.state == TrackingState.OK
        T = frame.T_cw.copy() if ok else None
        T_cr = frame.T_cr.copy() if ok and frame.T_cr is not None else None
        return TrackResult(
            index, timestamp, self.state, self.reason, T, int(len(frame.matched())), new_kf,
            frame.ref_kf if ok else -1, T_cr,
            {"map_update_replay": (ta - t0) * 1e3, "orb_extraction": (t1 - ta) * 1e3,
             "initial_pose_estimation": (t2 - t1) * 1e3,
             "track_local_map": (t3 - t2) * 1e3, "tracking_total": (t3 - t0) * 1e3,
             "waiting_for_mapper": self._waited * 1e3},
        )

    def _make_frame(self, index: int, timestamp: float, image: np.ndarray, extractor: JobExtractor) -> Frame:
        kp = extractor.extract(image)
        uvu = self.camera.undistort(kp.uv)
        return Frame(index, timestamp, kp.uv, uvu, kp.octave.astype(np.int64), kp.angle, kp.desc)

    # ---- initialization ----------------------------------------------------------------------
    def _initialize(self, frame: Frame) -> None:
        cfg = self.cfg
        if self.init_ref is None:
            if frame.n > cfg.init_min_keypoints:
                self.init_ref = frame
                self.prev_matched = frame.uvu.copy()
                self.state, self.reason = TrackingState.INITIALIZING, "reference frame chosen, waiting for parallax"
            else:
                self.reason = f"not enough keypoints to start ({frame.n} <= {cfg.init_min_keypoints})"
            return
        if frame.n <= cfg.init_min_keypoints:
            self._restart_initialization(f"not enough keypoints ({frame.n} <= {cfg.init_min_keypoints})")
            return
        matches = search_for_initialization(KeypointsView(self.init_ref), KeypointsView(frame), self.prev_matched,
                                            window=cfg.init_window, grid2=grid_of(frame, self.camera.image_bounds()))
        n_matches = int((matches >= 0).sum())
        if n_matches < cfg.init_min_matches:
            self._restart_initialization(f"too few matches with the reference frame ({n_matches} < {cfg.init_min_matches})")
            return
        ok = matches >= 0
        self.prev_matched[ok] = frame.uvu[matches[ok]]
        i1 = np.flatnonzero(ok)
        shift = float(np.median(np.linalg.norm(frame.uvu[matches[i1]] - self.init_ref.uvu[i1], axis=1)))
        if shift < cfg.init_min_shift_px:
            # a still camera gives an identity homography: say so rather than report a degenerate solve
            self.reason = (f"no camera motion yet: matched features moved {shift:.2f} px (median) since the reference "
                           f"frame, need {cfg.init_min_shift_px:.1f} px of parallax to initialize")
            return
        # a service's pool, else the device ORB extraction runs on (the paper's accelerated block)
        kwargs = {"run_job": self.run_job} if self.run_job is not None else ransac_target(self.orb_choice)
        try:
            res = initialize(self.init_ref.uvu[i1], frame.uvu[matches[i1]], self.camera.K, sigma=1.0,
                             iterations=cfg.init_iterations, seed=cfg.init_seed, **kwargs)
        except HetslamError as exc:  # a degenerate match set is a failed attempt, not a crash
            self.reason = f"initialization with the reference frame failed: {exc}"
            return
        if not res.ok:
            self.reason = f"initialization with the reference frame failed: {res.reason}"
            return
        tri = np.zeros(self.init_ref.n, bool)
        tri[i1] = np.asarray(res.triangulated, bool)
        pts = np.zeros((self.init_ref.n, 3))
        pts[i1] = res.points
        full_matches = np.full(self.init_ref.n, -1, np.int64)
        full_matches[i1] = matches[i1]
        try:
            kf0, kf1 = build_initial_map(self.map, self.init_ref, frame, full_matches, res.R21, res.t21, pts, tri,
                                         self.camera, self.kf_ids, self.point_ids)
        except (InitialMapError, HetslamError) as exc:
            self.reset()
            self.reason = f"initialization rejected: {exc}"
            return
        frame.point_ids = kf1.point_ids.copy()
        frame.ref_kf = kf1.id
        frame.T_cr = np.eye(4)
        self.last_init = (self.init_ref.index, kf0.id)  # the reference frame gets its pose only now
        self.emit(InitialMap(self.run, [self.map.keyframe_state(kf0.id), self.map.keyframe_state(kf1.id)],
                             [self.map.point_state(p) for p in self.map.points]))
        self.map._reset_changes()
        self.ref_kf = kf1.id
        self.last_kf_frame = frame.index
        self.state, self.reason = TrackingState.OK, f"initialized with {res.model} ({len(self.map.points)} points)"

    def _restart_initialization(self, why: str) -> None:
        self.init_ref, self.prev_matched = None, None
        self.state, self.reason = TrackingState.NOT_INITIALIZED, why

    # ---- pose from the previous frame or the reference keyframe ------------------------------
    def _track_pose(self, frame: Frame) -> tuple[bool, str]:
        self._refresh_last_frame()
        if self.state == TrackingState.LOST:
            if self.relocalize is not None and self.relocalize(self, frame):
                self.last_reloc_frame = frame.index
                return True, ""
            return False, "lost: relocalization found no matching keyframe"
        if self.velocity is not None and frame.index > self.last_reloc_frame + 1:
            ok, why = self._track_motion_model(frame)
            if ok:
                return ok, why
        return self._track_reference_keyframe(frame)

    def _refresh_last_frame(self) -> None:
        """Replace merged points and re-place the last frame on its (possibly moved) reference keyframe."""
        last = self.last
        if last is None:
            return
        idx = np.flatnonzero(last.point_ids >= 0)
        if len(idx):
            resolve = self.map.resolve
            last.point_ids[idx] = [resolve(i) for i in last.point_ids[idx].tolist()]
        if last.ref_kf in self.map.keyframes and last.T_cr is not None:
            last.T_cw = last.T_cr @ self.map.keyframes[last.ref_kf].T_cw

    def _track_motion_model(self, frame: Frame) -> tuple[bool, str]:
        last = self.last
        # the velocity is per frame interval; live input drops frames (a gap in the indices), and the
        # camera moved on meanwhile: predict over the whole gap, not one interval
        frame.T_cw = scale_motion(self.velocity, max(frame.index - last.index, 1)) @ last.T_cw
        idx = last.matched()
        if len(idx) == 0:
            return False, "no points in the last frame"
        ids = last.point_ids[idx]
        arr = self.map.point_arrays(ids)
        desc = arr["desc"]
        proj = project_points(arr["pos"], frame.T_cw, self.camera, self.pyramid)
        octave = last.octave[idx]
        for th in (self.cfg.motion_model_th, 2 * self.cfg.motion_model_th):
            n = self._project_and_match(frame, ids, proj, desc, th * self.pyramid.scale_factors[octave],
                                        octave - 1, octave + 1, angles=last.angle[idx])
            if n >= 20:
                break
        if n < 20:
            frame.point_ids[:] = -1
            return False, f"motion model: too few matches ({n} < 20)"
        n_in = self._optimize_pose(frame)
        if n_in < 10:
            return False, f"motion model: too few inliers after pose optimization ({n_in} < 10)"
        return True, ""

    def _track_reference_keyframe(self, frame: Frame) -> tuple[bool, str]:
        kf = self.map.keyframes.get(self.ref_kf)
        if kf is None:
            return False, "reference keyframe was culled"
        have = np.flatnonzero(kf.point_ids >= 0)
        idx, _ = match_by_descriptors(frame.desc, kf.desc[have], th=TH_LOW, nn_ratio=0.7,
                                      angle_a=frame.angle, angle_b=kf.angle[have])
        frame.point_ids[:] = -1
        m = idx >= 0
        frame.point_ids[m] = kf.point_ids[have[idx[m]]]
        n = int(m.sum())
        if n < 15:
            return False, f"reference keyframe: too few matches ({n} < 15)"
        frame.T_cw = (self.last.T_cw if self.last is not None and self.last.T_cw is not None else kf.T_cw).copy()
        n_in = self._optimize_pose(frame)
        if n_in < 10:
            return False, f"reference keyframe: too few inliers ({n_in} < 10)"
        return True, ""

    def _project_and_match(self, frame, ids, proj, desc, radius, min_level, max_level, angles=None,
                           nn_ratio=None, th=TH_HIGH) -> int:
        """Match projected map points into the frame; returns how many keypoints got a point."""
        vis = np.flatnonzero(proj.visible)
        if len(vis) == 0:
            return 0
        taken = frame.point_ids >= 0
        match, _ = search_by_projection(
            proj.uv[vis], np.asarray(radius)[vis], np.asarray(min_level)[vis], np.asarray(max_level)[vis], desc[vis],
            KeypointsView(frame), taken, th=th, nn_ratio=nn_ratio, query_angle=None if angles is None else angles[vis],
            grid=grid_of(frame, self.camera.image_bounds()),
        )
        ok = match >= 0
        frame.point_ids[match[ok]] = ids[vis[ok]]
        return int(ok.sum())

    def _optimize_pose(self, frame: Frame) -> int:
        idx = np.flatnonzero(frame.point_ids >= 0)
        if len(idx) < 3:
            frame.outlier[:] = False
            return 0
        pos = self.map.point_arrays(frame.point_ids[idx])["pos"]
        T, outlier, n_in = optimize_pose(frame.T_cw, pos, frame.uvu[idx],
                                         self.pyramid.inv_level_sigma2[frame.octave[idx]], self.camera.K)
        frame.T_cw = T
        frame.outlier[:] = False
        frame.pose_outliers[idx[outlier]] = True
        frame.point_ids[idx[outlier]] = -1  # ORB-SLAM2 discards outliers after the pose is found
        return int(n_in)

    # ---- local map ---------------------------------------------------------------------------
    def _local_keyframes(self, frame: Frame) -> list[int]:
        points = self.map.points
        pts = [points.get(pid) for pid in frame.point_ids[frame.point_ids >= 0].tolist()]
        # one C-level count over all observations; insertion order (first sighting) as a loop of
        # updates gives it, so most_common() breaks ties the same way
        counts = Counter(chain.from_iterable(p.observations for p in pts if p is not None))
        if not counts:
            return []
        local = [k for k, _ in counts.most_common() if k in self.map.keyframes]
        self.ref_kf = local[0]
        chosen = set(local)
        children = defaultdict(list)  # Map.children for every keyframe in one pass, same order
        for c, par in self.map.parent.items():
            children[par].append(c)
        for k in list(local):
            if len(chosen) >= self.cfg.max_local_keyframes:
                break
            extra = self.map.best_covisibles(k, 10) + children.get(k, []) + [self.map.parent.get(k, -1)]
            for e in extra:
                if e in self.map.keyframes and e not in chosen:
                    chosen.add(e)
                    local.append(e)
        return local

    def _track_local_map(self, frame: Frame) -> tuple[bool, str]:
        local_kfs = self._local_keyframes(frame)
        in_frame = sorted_unique(frame.point_ids[frame.point_ids >= 0])
        self.visible_ids.append(in_frame)
        ids = np.concatenate([self.map.keyframes[k].point_ids for k in local_kfs] or [np.zeros(0, np.int64)])
        ids = sorted_unique(ids[ids >= 0])  # ascending: on equal distances the lower id wins a keypoint
        cand = ids[not_in_sorted(ids, in_frame)]
        if len(cand):
            arr = self.map.point_arrays(cand)
            proj = project_points(arr["pos"], frame.T_cw, self.camera, self.pyramid, arr["normal"], arr["min_dist"],
                                  arr["max_dist"])
            self.visible_ids.append(arr["ids"][proj.visible])
            th = self.cfg.local_map_th if frame.index > self.last_reloc_frame + 2 else 5.0
            radius = th * np.where(proj.view_cos > 0.998, 2.5, 4.0) * self.pyramid.scale_factors[proj.level]
            self._project_and_match(frame, arr["ids"], proj, arr["desc"], radius, proj.level - 1, proj.level,
                                    nn_ratio=0.8)
        n_in = self._optimize_pose(frame)
        self.found_ids.append(frame.point_ids[frame.point_ids >= 0])
        frame.ref_kf = self.ref_kf
        need = 50 if frame.index < self.last_reloc_frame + self.cfg.fps else self.cfg.min_inliers_local_map
        if n_in < need:
            return False, f"local map: too few inliers ({n_in} < {need})"
        return True, ""

    # ---- after a tracked frame ---------------------------------------------------------------
    def _update_motion(self, frame: Frame) -> None:
        if self.last is not None and self.last.T_cw is not None and self.state == TrackingState.OK:
            # per frame interval, also after a gap of dropped frames
            step = frame.T_cw @ np.linalg.inv(self.last.T_cw)
            self.velocity = scale_motion(step, 1.0 / max(frame.index - self.last.index, 1))
        else:
            self.velocity = None
        ref = self.map.keyframes.get(frame.ref_kf)
        frame.T_cr = frame.T_cw @ np.linalg.inv(ref.T_cw) if ref is not None else None

    def _need_new_keyframe(self, frame: Frame) -> bool:
        """ORB-SLAM2's monocular keyframe decision."""
        n_kfs = len(self.map.keyframes)
        ref = self.map.keyframes.get(self.ref_kf)
        if ref is None:
            return True
        min_obs = 2 if n_kfs <= 2 else 3
        points = self.map.points
        ref_matches = sum(1 for p in map(points.get, ref.tracked_points().tolist())
                          if p is not None and len(p.observations) >= min_obs)
        n_in = len(frame.matched())
        idle = self.mapper_idle()
        c1a = frame.index >= self.last_kf_frame + self.cfg.fps
        c1b = idle or self.wait_for_mapper is not None
        # c1c: tracking is weak (ORB-SLAM2 uses it for stereo and RGB-D only; see below)
        c1c = n_in < ref_matches * WEAK_TRACKING_RATIO
        c2 = n_in < ref_matches * 0.9 and n_in > 15
        if not ((c1a or c1b or c1c) and c2):
            return False
        if not idle:
            if self.wait_for_mapper is None:
                # ORB-SLAM2: interrupt local BA so the mapper frees up sooner. Monocular ORB-SLAM2 then
                # inserts nothing; here a keyframe still goes in while tracking is weak (its stereo
                # rule: fewer than a quarter of the reference's matches) and fewer than 3 are queued,
                # so that a mapper slower than the camera does not let tracking run out of map.
                self.interrupt_mapper()
                return c1c and self.mapper_backlog() < MAX_QUEUED_KEYFRAMES
            t = time.perf_counter()
            self.wait_for_mapper()
            self._waited += time.perf_counter() - t
        return True

    def _create_keyframe(self, frame: Frame) -> int:
        kf = keyframe_from_frame(frame, self.kf_ids.next())
        self.map.add_keyframe(kf)
        self.map._reset_changes(point_state_changed=False)  # add_keyframe only links observations
        state = self.map.keyframe_state(kf.id)
        self.emit(NewKeyFrame(self.run, state, self.visible_ids.counts(), self.found_ids.counts()))
        self.visible_ids.clear()
        self.found_ids.clear()
        self.ref_kf = kf.id
        frame.ref_kf = kf.id
        frame.T_cr = np.eye(4)
        self.last_kf_frame = frame.index
        return kf.id

    def _on_lost(self, frame: Frame, why: str) -> None:
        if len(self.map.keyframes) <= self.cfg.reset_if_lost_with_keyframes and not self.cfg.localize_only:
            self.reset()
            self.reason = f"tracking lost soon after initialization, map reset ({why})"
            self.emit(ResetMap(self.run))
            return
        self.state, self.reason = TrackingState.LOST, why
        self.velocity = None
        frame.T_cw = None
