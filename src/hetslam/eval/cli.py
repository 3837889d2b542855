"""`hetslam eval TRAJECTORY GROUNDTRUTH [--json] [--plot FILE]`."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def add_commands(subparsers) -> None:
    p = subparsers.add_parser(
        "eval",
        help="Sim(3)-aligned ATE and RPE of a trajectory against ground truth (evo), with a plot",
        description="Compare TRAJECTORY with GROUNDTRUTH (TUM, KITTI or EuRoC format, detected). Files without "
        "timestamps (KITTI) are matched by index. Writes a top-view PNG of both.",
    )
    p.add_argument("trajectory", help="estimated trajectory file (T_wc)")
    p.add_argument("groundtruth", help="ground-truth trajectory file (T_wc)")
    p.add_argument("--json", action="store_true", help="print the figures as one JSON object")
    p.add_argument("--plot", default=None, help="PNG to write (default: TRAJECTORY's name + '_eval.png' beside it)")
    p.add_argument("--no-plot", action="store_true", help="do not write a plot")
    p.add_argument("--max-diff", type=float, default=0.01, help="max timestamp difference to match, s (default 0.01)")
    p.add_argument("--gt-times", default=None, help="times.txt for a KITTI ground truth without stamps")
    p.add_argument("--se3", action="store_true", help="align with SE(3) (no scale correction) instead of Sim(3)")
    p.set_defaults(func=_run_eval)


def default_plot_path(trajectory: str | Path) -> Path:
    t = Path(trajectory)
    return t.with_name(t.stem + "_eval.png")


def _run_eval(args: argparse.Namespace) -> int:
    from hetslam.eval.evaluate import evaluate
    from hetslam.eval.plot import plot_result

    result = evaluate(args.trajectory, args.groundtruth, max_diff=args.max_diff, gt_times=args.gt_times,
                      correct_scale=not args.se3, keep_aligned=not args.no_plot)
    if not args.no_plot:
        result["plot"] = str(plot_result(result, args.plot or default_plot_path(args.trajectory)))
    public = {k: v for k, v in result.items() if not k.startswith("_")}
    if args.json:
        print(json.dumps(public, indent=2))
        return 0
    pct = f"{public['ate_percent']:.3f} %" if public["ate_percent"] is not None else "n/a (no motion)"
    print(f"matched poses      {public['matched_poses']} (by {public['association']})")
    print(f"path length        {public['path_length_m']:.3f} m")
    print(f"ATE RMSE           {public['ate_rmse_m']:.4f} m  ({pct} of the path), {public['alignment']} aligned, "
          f"scale {public['scale']:.4f}")
    print(f"ATE mean / median / max  {public['ate_mean_m']:.4f} / {public['ate_median_m']:.4f} / {public['ate_max_m']:.4f} m")
    print(f"RPE trans RMSE     {public['rpe_trans_rmse']:.4f} m per frame")
    print(f"RPE rot RMSE       {public['rpe_rot_rmse_deg']:.4f} deg per frame")
    if "plot" in public:
        print(f"plot               {public['plot']}")
    return 0


def evaluate_into(trajectory: Path, groundtruth: Path, out: Path) -> dict:
    """A run's evaluation as `hetslam run --eval` reports it: eval.json and trajectory.png in out, one line."""
    from hetslam.eval import evaluate, plot_result

    result = evaluate(trajectory, groundtruth, keep_aligned=True)
    plot = plot_result(result, out / "trajectory.png")
    result = {k: v for k, v in result.items() if not k.startswith("_")}
    result["plot"] = str(plot)
    (out / "eval.json").write_text(json.dumps(result, indent=2))
    print(f"ATE RMSE (Sim(3)-aligned): {result['ate_rmse_m']:.4f} m = {result['ate_percent']:.2f} % of "
          f"{result['path_length_m']:.2f} m; RPE trans RMSE {result['rpe_trans_rmse']:.4f}; "
          f"{result['matched_poses']} poses; plot {plot}")
    return result
