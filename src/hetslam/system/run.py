"""`hetslam run`: a dataset through one in-process SLAM run, with progress and the output files."""

from __future__ import annotations

import logging
import sys
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from hetslam.errors import FrameError, HetslamError, SettingsError
from hetslam.io import Settings, find_settings, load_settings, open_dataset
from hetslam.io.settings import MissingSettingError
from hetslam.system.components import DEFAULTS, SlamOptions
from hetslam.system.live import DroppedFrame, LiveCamera
from hetslam.system.outputs import write_outputs
from hetslam.system.slam import SlamSystem

log = logging.getLogger("hetslam.run")


@dataclass
class RunSummary:
    frames: int
    tracked: int
    bad_frames: int
    first_ok: int | None
    keyframes: int
    map_points: int
    files: dict[str, Path]
    groundtruth: Path | None
    stopped_early: str = ""
    loops: int = 0
    relocalizations: int = 0


def resolve_settings(dataset_root: Path, settings: str | None) -> Path:
    if settings:
        return find_settings(settings)
    own = dataset_root / "settings.yaml"
    if own.is_file():
        return own
    raise SettingsError(f"{dataset_root}: no settings.yaml in the dataset; pass --settings FILE or a shipped name "
                        "such as KITTI04-12")


def load_dataset_settings(settings_path: Path, ds) -> Settings:
    """The settings file, with the fields it lacks from a ROS bag's CameraInfo (when the dataset has one)."""
    camera = getattr(ds, "camera_settings", None)
    try:
        return load_settings(settings_path, camera_fallback=camera,
                             fallback_source=f"{ds.root}: {getattr(ds, 'camera_info_topic', '')}")
    except MissingSettingError as exc:
        if hasattr(ds, "missing_camera_error") and camera is None and exc.key.startswith("Camera."):
            raise ds.missing_camera_error(settings_path, exc.key) from None
        raise


def _frames_or_errors(ds, n: int):
    """The first n frames of ds, an unreadable one as its FrameError (the run decides: skip or stop)."""
    it = iter(ds)
    for _ in range(n):
        try:
            yield next(it)
        except StopIteration:
            return
        except FrameError as exc:
            yield exc


def run_dataset(dataset: str | Path, out: str | Path, settings: str | None = None, mode: str = "offline",
                max_frames: int | None = None, stop_on_bad_frame: bool = False, progress: bool = True,
                run_job=None, loop_closing: bool = DEFAULTS.loop_closing, relocalization: bool = DEFAULTS.relocalization,
                vocabulary=None, save_map: str | Path | None = None, load_map: str | Path | None = None,
                localize_only: bool = False, accel: str = DEFAULTS.accel, speed: float = 1.0,
                topic: str | None = None, camera_info_topic: str | None = None, rosbag2: str | Path | None = None,
                observer=None, ba_solver: str = DEFAULTS.ba_solver, **tracker_overrides) -> RunSummary:
    """mode live: frames released at their timestamps, played `speed` times faster (system/live.py);
    vocabulary: a .hsv file (default: the shipped one); save_map: write the final map there;
    load_map: start from a saved map; localize_only: track against it without mapping (needs load_map).
    topic / camera_info_topic: a ROS bag's image and CameraInfo topics (hetslam.ros.bag_dataset);
    rosbag2: also write the run as a rosbag2 (MCAP) folder there (hetslam.ros.bag_output);
    observer: a RunObserver (system/observer.py, e.g. the viewer) fed from the tracking thread; the
    caller closes it. ba_solver: the local BA's LM, gtsam | schur (optimize/bundle.py).
    The defaults are the services' too (system/components.py)."""
    if not speed > 0:
        raise HetslamError(f"speed must be > 0, got {speed!r}")
    if localize_only and load_map is None:
        raise HetslamError("--localize-only tracks against a saved map: pass --load-map FILE")
    if rosbag2 is not None:
        from hetslam.ros.bag_output import check_bag_target

        check_bag_target(rosbag2)  # before the run, not after it
    ds = open_dataset(dataset, topic=topic, camera_info_topic=camera_info_topic)
    settings_path = resolve_settings(Path(dataset), settings)
    cfg = load_dataset_settings(settings_path, ds)
    width, height = ds.image_size
    cfg = cfg.with_image_size(width, height)
    options = SlamOptions(relocalization=relocalization, loop_closing=loop_closing, accel=accel,
                          localize_only=localize_only, vocabulary=str(vocabulary) if vocabulary is not None else None,
                          ba_solver=ba_solver)
    system = SlamSystem(cfg, run=Path(dataset).name, mode=mode, run_job=run_job, options=options,
                        load_map=load_map, need_vocabulary=save_map is not None, **tracker_overrides)
    vocab, vocab_name = system.vocabulary, system.components.vocabulary_name
    if observer is not None:
        observer.on_start(system.run, cfg.camera)
        system.attach_observer(observer)
    out = Path(out)
    bad, stopped = 0, ""
    n = len(ds) if max_frames is None else min(max_frames, len(ds))
    # a log file or pipe gets an update a few times a minute, a terminal a live bar
    bar = tqdm(total=n, desc="hetslam run", unit="frame", disable=not progress, file=sys.stderr,
               mininterval=0.1 if sys.stderr.isatty() else 10.0)
    frames = _frames_or_errors(ds, n)
    # live: a camera's pace, the newest frame tracked, the others dropped; else every frame in turn
    source = LiveCamera(frames, speed=speed) if mode == "live" else ((item, ()) for item in frames)
    try:
        for item, events in source:
            for ev in list(events) + ([item] if isinstance(item, FrameError) else []):
                if isinstance(ev, DroppedFrame):
                    system.record_dropped(ev.index, ev.timestamp, ev.reason)
                    bar.update(1)
                    continue
                bad += 1
                bar.update(1)
                if stop_on_bad_frame:
                    stopped = str(ev)
                    break
                log.warning("skipping bad frame: %s", ev)
            if stopped:
                break
            if item is None or isinstance(item, FrameError):
                continue
            res = system.process(item.index, item.timestamp, item.image)
            bar.set_postfix_str(f"{res.state.value} pts={res.n_tracked} kfs={len(system.tracker.map.keyframes)}")
            bar.update(1)
        system.finish()
    finally:
        if isinstance(source, LiveCamera):
            source.close()
        bar.close()
        system.close()
        files = write_outputs(out, system)  # whatever was computed reaches the disk, also on an error
    if rosbag2 is not None:
        from hetslam.ros.bag_output import write_rosbag2

        stamps, poses = system.frame_poses()
        files["rosbag2"] = write_rosbag2(rosbag2, system.run, stamps, poses, system.map_points()[1])
    if save_map is not None:
        from hetslam.map.persistence import save_map as write_map

        lc = system.mapper.loop_closer
        files["saved_map"] = write_map(system.mapper.map, save_map, cfg.camera, vocab, vocab_name,
                                       loop_edges=sorted(lc.loop_edges) if lc is not None else ())
    first_init = next((r.index for r in system.records if r.reason.startswith("initialized with")), None)
    ok = [r for r in system.records if r.state == "OK"]
    return RunSummary(
        frames=len(system.records), tracked=len(ok), bad_frames=bad, first_ok=first_init,
        keyframes=len(system.mapper.map.keyframes), map_points=len(system.mapper.map.points), files=files,
        groundtruth=ds.groundtruth_path, stopped_early=stopped,
        loops=len(system.mapper.loop_closer.loops) if system.mapper.loop_closer is not None else 0,
        relocalizations=sum(a.ok for a in system.relocalizer.attempts) if system.relocalizer is not None else 0,
    )

