"""`hetslam run`: a dataset through one in-process SLAM run, with progress and the output files."""

from __future__ import annotations

import logging
import sys
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from hetslam.errors import FrameError, SettingsError
from hetslam.io import find_settings, load_settings, open_dataset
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


def resolve_settings(dataset_root: Path, settings: str | None) -> Path:
    if settings:
        return find_settings(settings)
    own = dataset_root / "settings.yaml"
    if own.is_file():
        return own
    raise SettingsError(f"{dataset_root}: no settings.yaml in the dataset; pass --settings FILE or a shipped name "
                        "such as KITTI04-12")


def run_dataset(dataset: str | Path, out: str | Path, settings: str | None = None, mode: str = "offline",
                max_frames: int | None = None, stop_on_bad_frame: bool = False, progress: bool = True,
                run_job=None, **tracker_overrides) -> RunSummary:
    ds = open_dataset(dataset)
    settings_path = resolve_settings(Path(dataset), settings)
    cfg = load_settings(settings_path)
    width, height = ds.image_size
    cfg = cfg.with_image_size(width, height)
    system = SlamSystem(cfg, run=Path(dataset).name, mode=mode, run_job=run_job, **tracker_overrides)
    out = Path(out)
    bad, stopped = 0, ""
    n = len(ds) if max_frames is None else min(max_frames, len(ds))
    bar = tqdm(total=n, desc="hetslam run", unit="frame", disable=not progress, file=sys.stderr)
    it = iter(ds)
    try:
        for _ in range(n):
            try:
                frame = next(it)
            except StopIteration:
                break
            except FrameError as exc:
                bad += 1
                bar.update(1)
                if stop_on_bad_frame:
                    stopped = str(exc)
                    break
                log.warning("skipping bad frame: %s", exc)
                continue
            res = system.process(frame.index, frame.timestamp, frame.image)
            bar.set_postfix_str(f"{res.state.value} pts={res.n_tracked} kfs={len(system.tracker.map.keyframes)}")
            bar.update(1)
        system.finish()
    finally:
        bar.close()
        system.close()
        files = write_outputs(out, system)  # whatever was computed reaches the disk, also on an error
    ok = [r for r in system.records if r.state == "OK"]
    return RunSummary(
        frames=len(system.records), tracked=len(ok), bad_frames=bad, first_ok=ok[0].index if ok else None,
        keyframes=len(system.mapper.map.keyframes), map_points=len(system.mapper.map.points), files=files,
        groundtruth=ds.groundtruth_path, stopped_early=stopped,
    )
