"""Subcommands `hetslam run` and `hetslam demo`."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from hetslam.errors import DatasetError
from hetslam.system.run import RunSummary, run_dataset
from hetslam.system.slam import MODES
from hetslam.tracking.extraction import ORB_BACKENDS


def add_commands(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run monocular SLAM on a dataset (TUM, KITTI, EuRoC, image folder, video)")
    p.add_argument("dataset", help="dataset folder or video file")
    p.add_argument("--settings", help="ORB-SLAM2 settings YAML, or a shipped name (KITTI04-12, TUM1, ...); "
                                      "default: the dataset's own settings.yaml")
    p.add_argument("--out", default="out/run", help="output folder (default: out/run)")
    p.add_argument("--max-frames", type=int, help="stop after this many frames")
    p.add_argument("--mode", choices=MODES, default="offline",
                   help="offline (default): mapper concurrent, a needed keyframe waits for it; realtime: never wait "
                        "(live input); sync: map each keyframe before the next frame (repeatable runs)")
    p.add_argument("--accel", choices=ORB_BACKENDS, default="auto",
                   help="where ORB extraction runs, in this process: auto (default: the fastest backend found, "
                        "measured at start-up), numpy (the reference), opencl, cuda")
    p.add_argument("--stop-on-bad-frame", action="store_true", help="stop at an unreadable frame instead of skipping it")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--eval", action="store_true", help="evaluate against the dataset's ground truth afterwards")
    p.add_argument("--services", action="store_true",
                   help="drive the dataset through the service topology instead (same as `hetslam run-services`)")
    p.add_argument("--no-loop-closing", action="store_true", help="do not detect and close loops")
    p.add_argument("--no-relocalization", action="store_true", help="stay LOST instead of relocalizing")
    p.add_argument("--vocabulary", help="ORB vocabulary file (.hsv) for place recognition (default: the shipped one)")
    p.add_argument("--save-map", metavar="FILE", help="write the final map to FILE (.hsmap; atomic: temp file + rename)")
    p.add_argument("--load-map", metavar="FILE", help="start from a map saved with --save-map")
    p.add_argument("--localize-only", action="store_true",
                   help="track against the loaded map without mapping: no new keyframes or points (needs --load-map)")
    p.set_defaults(func=cmd_run)

    d = sub.add_parser("demo", help="render a simulator sequence, run SLAM on it, evaluate, print where outputs are")
    d.add_argument("--scenario", default="nonplanar", help="simulator scenario (default: nonplanar)")
    d.add_argument("--out", default="out/demo", help="output folder (default: out/demo)")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--frames", type=int, help="number of frames to render (default: the scenario's)")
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


def _evaluate(traj: Path, gt: Path, out: Path) -> dict:
    from hetslam.eval import evaluate, plot_result

    result = evaluate(traj, gt, keep_aligned=True)
    plot = plot_result(result, out / "trajectory.png")
    result = {k: v for k, v in result.items() if not k.startswith("_")}
    result["plot"] = str(plot)
    (out / "eval.json").write_text(json.dumps(result, indent=2))
    print(f"ATE RMSE (Sim(3)-aligned): {result['ate_rmse_m']:.4f} m = {result['ate_percent']:.2f} % of "
          f"{result['path_length_m']:.2f} m; RPE trans RMSE {result['rpe_trans_rmse']:.4f}; "
          f"{result['matched_poses']} poses; plot {plot}")
    return result


def cmd_run(args) -> int:
    if args.services:
        from hetslam.cli import main

        forwarded = ["run-services", args.dataset]
        if args.settings:
            forwarded += ["--settings", args.settings]
        if args.max_frames:
            forwarded += ["--max-frames", str(args.max_frames)]
        forwarded += ["--no-loop-closing"] if args.no_loop_closing else []
        forwarded += ["--no-relocalization"] if args.no_relocalization else []
        return main(forwarded)
    s = run_dataset(args.dataset, args.out, settings=args.settings, mode=args.mode,
                    max_frames=args.max_frames, stop_on_bad_frame=args.stop_on_bad_frame,
                    progress=not args.no_progress, loop_closing=not args.no_loop_closing,
                    relocalization=not args.no_relocalization, vocabulary=args.vocabulary, save_map=args.save_map,
                    load_map=args.load_map, localize_only=args.localize_only, accel=args.accel)
    _print_summary(s)
    if args.eval:
        if s.groundtruth is None:
            raise DatasetError(f"{args.dataset}: no ground truth found to evaluate against")
        if s.tracked < 3:
            print(f"not evaluated: only {s.tracked} frames were tracked (see {s.files['states']} for why)")
        else:
            _evaluate(s.files["trajectory"], s.groundtruth, Path(args.out))
    return 1 if s.stopped_early else 0


def cmd_demo(args) -> int:
    from hetslam.sim import render_scenario

    out = Path(args.out)
    print(f"rendering simulator scenario '{args.scenario}' ...", file=sys.stderr)
    seq = render_scenario(args.scenario, out / "sequence", seed=args.seed, frames=args.frames)
    s = run_dataset(seq, out)
    _print_summary(s)
    if s.groundtruth is not None and s.tracked > 2:
        _evaluate(s.files["trajectory"], s.groundtruth, out)
    print(f"demo outputs in {out.resolve()}")
    return 0
