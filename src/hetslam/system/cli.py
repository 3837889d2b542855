"""Subcommands `hetslam run` and `hetslam demo`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hetslam.errors import DatasetError, HetslamError
from hetslam.eval.cli import evaluate_into
from hetslam.system.components import DEFAULTS
from hetslam.system.run import RunSummary, resolve_settings, run_dataset
from hetslam.system.slam import MODES
from hetslam.tracking.extraction import ORB_BACKENDS
from hetslam.viewer.run_hook import add_view_flags, observer_from_args


def add_commands(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run monocular SLAM on a dataset (TUM, KITTI, EuRoC, image folder, video)")
    p.add_argument("dataset", help="dataset folder, video file, or ROS bag (.bag, .mcap, .db3, rosbag2 folder; "
                                   "with --topic)")
    p.add_argument("--settings", help="ORB-SLAM2 settings YAML, or a shipped name (KITTI04-12, TUM1, ...); "
                                      "default: the dataset's own settings.yaml")
    p.add_argument("--out", default="out/run", help="output folder (default: out/run)")
    p.add_argument("--max-frames", type=int, help="stop after this many frames")
    p.add_argument("--mode", choices=MODES, default="offline",
                   help="offline (default): mapper concurrent, a needed keyframe waits for it; realtime: never wait "
                        "for the mapper; live: frames released at their timestamps as a camera delivers them, the "
                        "newest tracked, the rest dropped (DROPPED in states.csv); sync: map each keyframe before "
                        "the next frame (repeatable runs)")
    p.add_argument("--speed", type=float, default=1.0,
                   help="--mode live: play the dataset this many times faster than its timestamps (default 1; "
                        "e.g. 3 makes a 10 fps dataset a 30 fps camera)")
    p.add_argument("--accel", choices=ORB_BACKENDS, default="auto",
                   help="where ORB extraction runs, in this process: auto (default: the fastest backend found, "
                        "measured at start-up), numpy (the reference), opencl, cuda")
    p.add_argument("--ba-solver", choices=("gtsam", "schur"), default=DEFAULTS.ba_solver,
                   help="the local BA's Levenberg-Marquardt: gtsam or schur (g2o's LM with the Schur complement as "
                        f"array code, optimize/schur_lm.py); default {DEFAULTS.ba_solver}")
    p.add_argument("--stop-on-bad-frame", action="store_true", help="stop at an unreadable frame instead of skipping it")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--eval", action="store_true", help="evaluate against the dataset's ground truth afterwards")
    p.add_argument("--services", action="store_true",
                   help="drive the dataset through a fresh service topology instead (`hetslam run-services`; needs "
                        "the services extra): --out, --eval, --mode offline|realtime|live, --accel, --settings, "
                        "--max-frames, --vocabulary, --no-loop-closing, --no-relocalization and --no-progress apply "
                        "there, the map and bad-frame flags are refused")
    p.add_argument("--secure", action="store_true", help="with --services: a secure topology (`hetslam up --secure`)")
    p.add_argument("--secrets", help="with --services: the secure topology's certificates folder (made if missing; "
                                     "default $HETSLAM_SECRETS)")
    p.add_argument("--no-loop-closing", action="store_true", help="do not detect and close loops")
    p.add_argument("--no-relocalization", action="store_true", help="stay LOST instead of relocalizing")
    p.add_argument("--vocabulary", help="ORB vocabulary file (.hsv) for place recognition (default: the shipped one)")
    p.add_argument("--save-map", metavar="FILE", help="write the final map to FILE (.hsmap; atomic: temp file + rename)")
    p.add_argument("--load-map", metavar="FILE", help="start from a map saved with --save-map")
    p.add_argument("--localize-only", action="store_true",
                   help="track against the loaded map without mapping: no new keyframes or points (needs --load-map)")
    # ROS (the ros extra; docs/ros.md)
    p.add_argument("--topic", help="a ROS bag's image topic (sensor_msgs/Image mono8 | rgb8 | bgr8, or CompressedImage)")
    p.add_argument("--camera-info", metavar="TOPIC",
                   help="a ROS bag's sensor_msgs/CameraInfo topic for the camera fields the settings file lacks "
                        "(default: the image topic's sibling camera_info, or the bag's only one)")
    p.add_argument("--rosbag2", metavar="DIR",
                   help="also write the run as a rosbag2 (MCAP) into the new folder DIR: /tf, PoseStamped, Path, "
                        "PointCloud2 map (needs the ros extra)")
    add_view_flags(p)
    p.set_defaults(func=cmd_run)

    d = sub.add_parser("demo", help="render a simulator sequence, run SLAM on it, evaluate, print where outputs are")
    d.add_argument("--scenario", default="nonplanar", help="simulator scenario (default: nonplanar)")
    d.add_argument("--out", default="out/demo", help="output folder (default: out/demo)")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--frames", type=int, help="number of frames to render (default: the scenario's)")
    add_view_flags(d)
    d.set_defaults(func=cmd_demo)


def _print_summary(s: RunSummary) -> None:
    first = "never" if s.first_ok is None else f"at frame {s.first_ok}"  # the frame whose pair initialized
    print(f"frames: {s.frames}  tracked: {s.tracked}  initialized: {first}  keyframes: {s.keyframes}  "
          f"map points: {s.map_points}  bad frames skipped: {s.bad_frames}  loops closed: {s.loops}  "
          f"relocalizations: {s.relocalizations}")
    if s.stopped_early:
        print(f"stopped early at a bad frame: {s.stopped_early}")
    for name, path in s.files.items():
        print(f"  {name:11s} {path}")


# `hetslam run --services`: the run flags and what they become for `hetslam run-services`, and the
# ones that have no meaning on the services (refused by name, with why, rather than dropped).
SERVICE_REFUSED = {
    "save_map": ("--save-map", "the mapper service keeps its maps in the store, not in .hsmap files"),
    "load_map": ("--load-map", "the services start every run from an empty map"),
    "localize_only": ("--localize-only", "it needs --load-map"),
    "stop_on_bad_frame": ("--stop-on-bad-frame", "the feed skips an unreadable frame and counts it"),
    "rosbag2": ("--rosbag2", "fetch GET /runs/{run}/trajectory?format=rosbag2 from the REST API instead"),
    "camera_info": ("--camera-info", "the services take the camera from their settings file"),
}


def services_argv(args) -> list[str]:
    """`hetslam run --services ...` as `hetslam run-services ...` argv; HetslamError names every flag
    that cannot be honoured there."""
    refused = [f"{flag} ({why})" for dest, (flag, why) in SERVICE_REFUSED.items() if getattr(args, dest, None)]
    if getattr(args, "view", False) or getattr(args, "rerun_save", None):
        refused.append("--view/--rerun-save (watch a services run with `hetslam view RUN`)")
    if getattr(args, "speed", 1.0) != 1.0:
        refused.append("--speed (the feed plays a dataset at its own timestamps)")
    if getattr(args, "ba_solver", DEFAULTS.ba_solver) != DEFAULTS.ba_solver:
        refused.append("--ba-solver (the mapper service takes it from its own config: ba_solver, or "
                       "`hetslam-mapper --ba-solver`)")
    if args.mode == "sync":
        refused.append("--mode sync (tracker and mapper are separate processes: sync exists in-process only)")
    if refused:
        raise HetslamError(f"hetslam run --services: not available on the services: {'; '.join(refused)}; "
                           "run without --services for these")
    # the services run in other folders: a settings file by its absolute path (the dataset's own
    # settings.yaml when --settings is not given, as an in-process run)
    settings = resolve_settings(Path(args.dataset), args.settings)
    argv = ["run-services", args.dataset, "--invoked-as", "hetslam run --services", "--settings",
            str(settings.resolve()), "--out", args.out, "--accel", args.accel]
    argv += ["--max-frames", str(args.max_frames)] if args.max_frames else []
    argv += ["--topic", args.topic] if getattr(args, "topic", None) else []
    # offline: the tracker waits for the mapper; live: also the feed at the dataset's timestamps
    argv += ["--realtime"] if args.mode in ("realtime", "live") else []
    argv += ["--rate", "realtime"] if args.mode == "live" else []
    argv += ["--no-loop-closing"] if args.no_loop_closing else []
    argv += ["--no-relocalization"] if args.no_relocalization else []
    argv += ["--vocabulary", str(Path(args.vocabulary).resolve())] if args.vocabulary else []
    argv += ["--eval"] if args.eval else []
    argv += ["--no-progress"] if args.no_progress else []
    argv += ["--secure"] if getattr(args, "secure", False) else []
    argv += ["--secrets", str(Path(args.secrets).resolve())] if getattr(args, "secrets", None) else []
    return argv


def cmd_run(args) -> int:
    if args.services:
        from hetslam.cli import main

        return main(services_argv(args))
    if args.secure or args.secrets:
        raise HetslamError("--secure and --secrets make the services' topology secure: they need --services")
    if args.speed != 1.0 and args.mode != "live":
        raise HetslamError(f"--speed {args.speed:g} paces live input: it needs --mode live (got --mode {args.mode})")
    observer = observer_from_args(args, Path(args.dataset).name, "hetslam run")
    try:
        s = run_dataset(args.dataset, args.out, settings=args.settings, mode=args.mode, speed=args.speed,
                        max_frames=args.max_frames, stop_on_bad_frame=args.stop_on_bad_frame,
                        progress=not args.no_progress, loop_closing=not args.no_loop_closing,
                        relocalization=not args.no_relocalization, vocabulary=args.vocabulary, save_map=args.save_map,
                        load_map=args.load_map, localize_only=args.localize_only, accel=args.accel, observer=observer,
                        topic=args.topic, camera_info_topic=args.camera_info, rosbag2=args.rosbag2,
                        ba_solver=args.ba_solver)
    finally:
        if observer is not None:
            observer.close()
    _print_summary(s)
    if args.eval:
        if s.groundtruth is None:
            raise DatasetError(f"{args.dataset}: no ground truth found to evaluate against")
        if s.tracked < 3:
            print(f"not evaluated: only {s.tracked} frames were tracked (see {s.files['states']} for why)")
        else:
            evaluate_into(s.files["trajectory"], s.groundtruth, Path(args.out))
    return 1 if s.stopped_early else 0


def cmd_demo(args) -> int:
    from hetslam.sim import render_scenario

    out = Path(args.out)
    observer = observer_from_args(args, f"demo-{args.scenario}", "hetslam demo")  # a missing extra: before any work
    try:
        print(f"rendering simulator scenario '{args.scenario}' ...", file=sys.stderr)
        seq = render_scenario(args.scenario, out / "sequence", seed=args.seed, frames=args.frames)
        s = run_dataset(seq, out, observer=observer)
    finally:
        if observer is not None:
            observer.close()
    if args.rerun_save:
        print(f"rerun recording: {Path(args.rerun_save).resolve()}")
    _print_summary(s)
    if s.groundtruth is not None and s.tracked > 2:
        evaluate_into(s.files["trajectory"], s.groundtruth, out)
    print(f"demo outputs in {out.resolve()}")
    return 0
