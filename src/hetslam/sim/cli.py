"""`hetslam sim SCENARIO --out DIR [--seed N] [--frames N]`."""

from __future__ import annotations

import argparse

from hetslam.sim.scenarios import SCENARIOS, render_scenario, scenario_poses


def add_commands(subparsers) -> None:
    p = subparsers.add_parser(
        "sim",
        help="render a synthetic sequence with exact ground truth (TUM layout)",
        description="Render a simulator scenario into DIR: rgb/, rgb.txt, groundtruth.txt (TUM), settings.yaml. "
        + "Scenarios: " + "; ".join(f"{s.name}: {s.description} ({s.frames} frames)" for s in SCENARIOS.values()),
    )
    p.add_argument("scenario", choices=sorted(SCENARIOS), help="which scene and camera path")
    p.add_argument("--out", required=True, help="output folder (created)")
    p.add_argument("--seed", type=int, default=0, help="seed of textures and image noise (default 0)")
    p.add_argument("--frames", type=int, default=None, help="number of frames (default: the scenario's)")
    p.add_argument("--depth", action="store_true", help="also write depth/ and depth.txt (TUM, metres x 5000)")
    p.add_argument("--noise", type=float, default=1.0, help="sensor noise sigma in gray levels (default 1)")
    p.set_defaults(func=_run_sim)


def _run_sim(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    total = len(scenario_poses(args.scenario, args.frames))  # checks --frames before any output
    bar = tqdm(total=total, desc=f"sim {args.scenario}", unit="frame")

    def progress(done: int, total: int) -> None:
        bar.total = total
        bar.update(done - bar.n)

    try:
        out = render_scenario(args.scenario, args.out, seed=args.seed, frames=args.frames, depth=args.depth,
                              noise_sigma=args.noise, progress=progress)
    finally:
        bar.close()
    print(f"wrote {out} (rgb.txt, rgb/, groundtruth.txt, settings.yaml, scenario.json)")
    return 0
