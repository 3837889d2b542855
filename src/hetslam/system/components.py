"""The SLAM components of a run, built from settings in one place.

The in-process SlamSystem (`hetslam run`, `demo`) and the tracker and mapper services build their
tracker, relocalizer, local mapper and loop closer here, so they share one set of defaults
(SlamOptions) and one way to wire them: what `hetslam run` does on one machine is what the services
do across processes. Only the wiring around the components (channels, a mapper child process, Zenoh)
differs between the two, and stays with SlamSystem and the services.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from hetslam.io.settings import Settings


@dataclass(frozen=True)
class SlamOptions:
    """What a run does beyond tracking and local mapping. The defaults are ORB-SLAM2's."""

    relocalization: bool = True  # a LOST tracker relocalizes on its map (needs the vocabulary)
    loop_closing: bool = True  # the mapper detects and closes loops after each keyframe (needs the vocabulary)
    local_ba: bool = True  # local bundle adjustment after each keyframe
    ba_solver: str = "schur"  # the local BA's LM: gtsam | schur (g2o's LM as array code); = optimize.bundle.LOCAL_BA_SOLVER
    accel: str = "auto"  # where ORB extraction runs (tracking/extraction.py): auto | numpy | opencl | cuda
    localize_only: bool = False  # track against a loaded map, no new keyframes or points
    vocabulary: str | None = None  # ORB vocabulary file (.hsv); None: the shipped one, loaded when needed


DEFAULTS = SlamOptions()


def tracker_config(settings: Settings, **overrides):
    """TrackerConfig from the settings' ORB extractor and camera rate; overrides set any other field."""
    from hetslam.tracking.tracker import TrackerConfig

    o = settings.orb
    cfg = TrackerConfig(n_features=o.n_features, scale_factor=o.scale_factor, n_levels=o.n_levels,
                        ini_th_fast=o.ini_th_fast, min_th_fast=o.min_th_fast, fps=settings.camera.fps)
    for k, v in overrides.items():
        if not hasattr(cfg, k):
            raise TypeError(f"TrackerConfig has no field {k!r}")
        setattr(cfg, k, v)
    return cfg


class SlamComponents:
    """Builds the components of runs that share one vocabulary (one per process: every run's
    relocalizer and loop closer read it, none writes it).

    vocabulary: a loaded Vocabulary to use as is (a loaded map brings its own); else options.vocabulary
    or the shipped file is loaded here when relocalization or loop closing (or `need_vocabulary`,
    e.g. for loading or saving a map) needs it."""

    def __init__(self, options: SlamOptions = DEFAULTS, vocabulary=None, need_vocabulary: bool = False) -> None:
        self.options = options
        self.vocabulary = vocabulary
        self.vocabulary_name = ""
        if vocabulary is None and (options.relocalization or options.loop_closing or need_vocabulary):
            from hetslam.vocab import default_vocabulary_path, load_vocabulary

            path = Path(options.vocabulary) if options.vocabulary else default_vocabulary_path()
            self.vocabulary = load_vocabulary(path)
            self.vocabulary_name = path.name

    def relocalizer(self):
        """A Relocalizer (its own keyframe database, following one tracker's map), or None when off."""
        if not self.options.relocalization:
            return None
        from hetslam.tracking.relocalization import Relocalizer

        return Relocalizer(self.vocabulary)

    def tracker(self, settings: Settings, emit: Callable[[object], None], *, run: str, relocalizer=None,
                run_job: Callable | None = None, mapper_idle: Callable[[], bool] = lambda: True,
                wait_for_mapper: Callable[[], None] | None = None, interrupt_mapper: Callable[[], None] = lambda: None,
                mapper_backlog: Callable[[], int] = lambda: 0, **tracker_overrides):
        """A Tracker for one run; tracker_overrides set TrackerConfig fields (tests, benchmarks).
        mapper_idle / wait_for_mapper / interrupt_mapper / mapper_backlog: how it sees the mapper."""
        from hetslam.tracking.tracker import Tracker

        overrides = {"accel": self.options.accel, "localize_only": self.options.localize_only} | tracker_overrides
        return Tracker(settings.camera, tracker_config(settings, **overrides), emit, run=run, run_job=run_job,
                       mapper_idle=mapper_idle, wait_for_mapper=wait_for_mapper, relocalize=relocalizer,
                       interrupt_mapper=interrupt_mapper, mapper_backlog=mapper_backlog)

    def loop_closer(self, settings: Settings):
        """A LoopCloser for one run's mapper, or None when loop closing is off (or the run only localizes)."""
        if not self.options.loop_closing or self.options.localize_only:
            return None
        from hetslam.loop.loop_closer import LoopCloser

        return LoopCloser(settings.camera, self.vocabulary)

    def local_mapper(self, settings: Settings, emit: Callable[[object], None], *, run: str, pyramid=None):
        """A LocalMapper for one run with its loop closer; pyramid: the tracker's (default: the settings')."""
        from hetslam.map import ScalePyramid
        from hetslam.mapping.local_mapper import LocalMapper

        if pyramid is None:
            pyramid = ScalePyramid(settings.orb.scale_factor, settings.orb.n_levels)
        return LocalMapper(settings.camera, pyramid, emit, run=run, local_ba=self.options.local_ba,
                           loop_closer=self.loop_closer(settings), ba_solver=self.options.ba_solver)
