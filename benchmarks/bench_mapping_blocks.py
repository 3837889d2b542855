"""Local-mapping and loop-closing blocks of two source trees side by side on the KITTI subset.

The mapping counterpart of bench_tracking_blocks.py (whose tree export and per-run child process it
uses): the whole sequence runs once per tree and round, in alternating order, each in a subprocess
with that tree first on PYTHONPATH; the Table-1 rows come from each run's timing.json. Each round
also times cv2.ORB_create(2000, 1.2, 8).detectAndCompute on the first frame, the yardstick for how
fast the machine was in that minute. Prints per block the mean over keyframes (Table 1 gives means),
median over rounds, the new/old ratio, and per tree keyframes, map points, tracked frames and ATE.

    PYTHONPATH=$PWD/src .venv/bin/python benchmarks/bench_mapping_blocks.py --old fe080ea [--rounds 2]
        [--mode sync|offline|realtime] [--frames N] [DATASET]

sync (the default) maps every keyframe before the next frame: the same keyframes in both trees as
long as results are unchanged, so the block means compare like with like. The n columns are the
keyframes that ran a block (per round): compute_sim3's n is the number of Compute Sim3 attempts.
Trees from e64e931 on time the keyframe's bag of words apart (keyframe_bow); older ones count it in
candidate_detection, so compare "candidate_detection + keyframe_bow" across such trees.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_tracking_blocks import DEFAULT, cv2_orb_ms, export_tree, run_child  # noqa: E402

MAPPING_ROWS = ("new_keyframe_processing", "map_point_culling_new_points", "local_ba", "keyframe_culling",
                "local_mapping_total")
LOOP_ROWS = ("keyframe_bow", "candidate_detection", "compute_sim3", "loop_closing_total")
# candidate detection with the keyframe's bag of words, the row older trees timed as one block
DETECTION_WITH_BOW = "candidate_detection + keyframe_bow"
PAPER = {"new_keyframe_processing": 16.87, "map_point_culling_new_points": 103.31, "local_ba": 156.45,
         "keyframe_culling": 6.97, "local_mapping_total": 283.60, "loop_closing_total": 3.80}


def run_tree(src: Path, dataset: str, mode: str, frames: int, work: Path) -> dict:
    summary, out = run_child(src, dataset, mode, frames, work)
    timing = json.loads((out / "timing.json").read_text())
    blocks = {}
    for section, rows in (("local_mapping", MAPPING_ROWS), ("loop_closing", LOOP_ROWS)):
        for r in rows:
            b = timing.get(section, {}).get(r) or {}
            blocks[r] = (b.get("mean_ms") or float("nan"), b.get("count") or b.get("n") or 0)
    bow = blocks["keyframe_bow"][0]
    blocks[DETECTION_WITH_BOW] = (blocks["candidate_detection"][0] + (0.0 if np.isnan(bow) else bow),
                                  blocks["candidate_detection"][1])
    blocks["tracking_total"] = (timing["tracking"]["tracking_total"]["median_ms"], 0)
    summary["blocks"] = blocks
    summary["throughput"] = timing.get("throughput", {})
    return summary


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset", nargs="?", default=str(DEFAULT))
    ap.add_argument("--old", required=True, help="git commit (or ref) of the old code")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--mode", default="sync", choices=["sync", "offline", "realtime"])
    ap.add_argument("--frames", type=int, default=0, help="first N frames only (0: all)")
    args = ap.parse_args()
    if not Path(args.dataset).exists():
        print(f"dataset not found: {args.dataset}", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="bench-mapping-") as tmp:
        work = Path(tmp)
        trees = {"old": export_tree(args.old, Path(tempfile.mkdtemp(dir=work))),
                 "new": Path(__file__).resolve().parents[1] / "src"}
        runs: dict[str, list[dict]] = {"old": [], "new": []}
        orb = []
        for r in range(args.rounds):
            for name in (("old", "new") if r % 2 == 0 else ("new", "old")):
                runs[name].append(run_tree(trees[name], args.dataset, args.mode, args.frames, work))
                b = runs[name][-1]["blocks"]
                print(f"round {r + 1} {name}: local mapping {b['local_mapping_total'][0]:.1f} ms/KF, "
                      f"local BA {b['local_ba'][0]:.1f}, wall {runs[name][-1]['wall_s']:.1f} s", file=sys.stderr)
            orb.append(cv2_orb_ms(args.dataset))
    orb_ms = float(np.median(orb))
    print(f"mode {args.mode}, {args.rounds} rounds (alternating order), old = {args.old}, new = working tree; "
          f"cv2 ORB yardstick {orb_ms:.2f} ms (median of rounds)\n")
    print("| block (mean ms per keyframe) | old | new | new/old | n old | n new | paper (i5 laptop) |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for row in MAPPING_ROWS + LOOP_ROWS + (DETECTION_WITH_BOW, "tracking_total"):
        v = {n: float(np.nanmedian([x["blocks"][row][0] for x in runs[n]])) for n in runs}
        c = {n: "/".join(str(x["blocks"][row][1]) for x in runs[n]) for n in runs}  # keyframes per round
        ratio = v["new"] / v["old"] if v["old"] > 0 else float("nan")
        label = "tracking total (median ms per frame)" if row == "tracking_total" else row
        print(f"| {label} | {v['old']:.1f} | {v['new']:.1f} | {ratio:.2f} | {c['old']} | {c['new']} | {PAPER.get(row, '')} |")
    wall = {n: float(np.median([x["wall_s"] for x in runs[n]])) for n in runs}
    print(f"| whole run, wall s | {wall['old']:.1f} | {wall['new']:.1f} | {wall['new'] / wall['old']:.2f} | | | |")
    print(f"| cv2 ORB yardstick, ms | {orb_ms:.2f} | {orb_ms:.2f} | | | | |\n")
    for n in ("old", "new"):
        x = runs[n]
        ate = [f"{a['ate_percent']:.3f}" if a["ate_percent"] is not None else "-" for a in x]
        print(f"{n}: tracked {[a['tracked'] for a in x]}, keyframes {[a['keyframes'] for a in x]}, "
              f"map points {[a['map_points'] for a in x]}, ATE % {ate}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
