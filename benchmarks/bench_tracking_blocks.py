"""Tracking blocks of two source trees side by side on the KITTI subset, with the cv2 ORB yardstick.

Exports an older commit's src/ (git archive) next to this checkout's, then runs the whole sequence
once per tree and round, in alternating order (old/new, new/old, ...), each in a subprocess with that
tree first on PYTHONPATH, and reads the per-frame block times from the run's timing.json. Each round
also times cv2.ORB_create(2000, 1.2, 8).detectAndCompute on the first frame (the yardstick; the
issue's target is median(initial pose estimation) + median(track local map) <= 0.94 x its median).
Prints the Table-1 tracking rows (median over rounds of each run's median and mean), the ratios, and
per tree the tracked frames, keyframes and ATE, so a change of results shows next to the times.
A second table divides every block by the same run's ORB extraction median: on a shared box whose
load changes between runs, that in-run yardstick (code both trees share, where they do) keeps a
change of the tracking blocks apart from a change of load.

    PYTHONPATH=$PWD/src .venv/bin/python benchmarks/bench_tracking_blocks.py --old 9380552 [--rounds 3]
        [--mode sync|offline] [--frames N] [DATASET]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = ROOT.parent / "shared" / "datasets" / "kitti07-000-159"
ROWS = ("map_update_replay", "orb_extraction", "initial_pose_estimation", "track_local_map", "tracking_total")
TARGET_RATIO = 0.94

# One run in a child process: the tree under test is first on its PYTHONPATH.
RUNNER = r"""
import json, sys, time
from pathlib import Path
from hetslam.system.run import run_dataset
from hetslam.eval import evaluate
dataset, out, mode, frames = sys.argv[1], Path(sys.argv[2]), sys.argv[3], int(sys.argv[4])
t0 = time.perf_counter()
s = run_dataset(dataset, out, settings="KITTI04-12", mode=mode, progress=False, max_frames=frames or None)
wall = time.perf_counter() - t0  # the whole run, start-up and the mapper's last keyframes included
try:
    ate = evaluate(out / "trajectory.tum", Path(dataset) / "groundtruth.txt")["ate_percent"]
except Exception as exc:  # too few frames for an evaluation: report the times anyway
    ate = None
states = [line.split(",")[2] for line in (out / "states.csv").read_text().splitlines()[1:]]
kf_stamps = [line.split()[0] for line in (out / "keyframes.tum").read_text().splitlines() if line and line[0] != "#"]
print(json.dumps({"wall_s": wall, "tracked": s.tracked, "keyframes": s.keyframes, "map_points": s.map_points, "ate_percent": ate,
                  "states": "".join("1" if st == "OK" else "0" for st in states), "kf_stamps": kf_stamps}))
"""


def export_tree(ref: str, dest: Path) -> Path:
    """src/ of ref under dest, and settings/ where ref still kept the shipped settings next to src/."""
    listed = subprocess.run(["git", "-C", str(ROOT), "ls-tree", "--name-only", ref], check=True, capture_output=True,
                            text=True).stdout.split()
    paths = ["src"] + (["settings"] if "settings" in listed else [])
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", ref, *paths], check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
    return dest / "src"


def run_child(src: Path, dataset: str, mode: str, frames: int, work: Path) -> tuple[dict, Path]:
    """One RUNNER run with src first on PYTHONPATH -> (its summary line, its output folder)."""
    out = Path(tempfile.mkdtemp(prefix="run-", dir=work))
    env = dict(os.environ, PYTHONPATH=str(src))
    proc = subprocess.run([sys.executable, "-c", RUNNER, dataset, str(out), mode, str(frames)], env=env,
                          capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"run with {src} failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1]), out


def run_tree(src: Path, dataset: str, mode: str, frames: int, work: Path) -> dict:
    summary, out = run_child(src, dataset, mode, frames, work)
    timing = json.loads((out / "timing.json").read_text())["tracking"]
    summary["blocks"] = {r: (timing[r]["median_ms"], timing[r]["mean_ms"]) for r in ROWS}
    return summary


def cv2_orb_ms(dataset: str, repeat: int = 30) -> float:
    import cv2

    cv2.setNumThreads(1)  # as the tracker (TrackerConfig.opencv_threads)
    img = cv2.imread(str(sorted((Path(dataset) / "rgb").glob("*.png"))[0]), cv2.IMREAD_GRAYSCALE)
    orb = cv2.ORB_create(2000, 1.2, 8)
    orb.detectAndCompute(img, None)
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        orb.detectAndCompute(img, None)
        ts.append(time.perf_counter() - t)
    return float(np.median(ts) * 1e3)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset", nargs="?", default=str(DEFAULT))
    ap.add_argument("--old", required=True, help="git commit (or ref) of the old code")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--mode", default="sync", choices=["sync", "offline"])
    ap.add_argument("--frames", type=int, default=0, help="first N frames only (0: all)")
    args = ap.parse_args()
    if not Path(args.dataset).exists():
        print(f"dataset not found: {args.dataset}", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="bench-blocks-") as tmp:
        work = Path(tmp)
        trees = {"old": export_tree(args.old, Path(tempfile.mkdtemp(dir=work))), "new": ROOT / "src"}
        runs: dict[str, list[dict]] = {"old": [], "new": []}
        orb = []
        for r in range(args.rounds):
            order = ("old", "new") if r % 2 == 0 else ("new", "old")
            for name in order:
                runs[name].append(run_tree(trees[name], args.dataset, args.mode, args.frames, work))
                b = runs[name][-1]["blocks"]
                print(f"round {r + 1} {name}: initial pose {b['initial_pose_estimation'][0]:.2f} ms, "
                      f"local map {b['track_local_map'][0]:.2f} ms (medians)", file=sys.stderr)
            orb.append(cv2_orb_ms(args.dataset))
    orb_ms = float(np.median(orb))
    print(f"mode {args.mode}, {args.rounds} rounds (alternating order), old = {args.old}, new = working tree\n")
    print("| block (ms per frame) | old median | old mean | new median | new mean | new/old (median) |")
    print("|---|---|---|---|---|---|")
    med = {}
    for row in ROWS:
        vals = {n: (float(np.median([x["blocks"][row][0] for x in runs[n]])),
                    float(np.median([x["blocks"][row][1] for x in runs[n]]))) for n in runs}
        med[row] = {n: vals[n][0] for n in vals}
        ratio = vals["new"][0] / vals["old"][0] if vals["old"][0] > 0 else float("nan")
        print(f"| {row} | {vals['old'][0]:.2f} | {vals['old'][1]:.2f} | {vals['new'][0]:.2f} | {vals['new'][1]:.2f} "
              f"| {ratio:.2f} |")
    print(f"| cv2 ORB 2000/1.2/8 (yardstick) | {orb_ms:.2f} | | {orb_ms:.2f} | | |")
    wall = {n: float(np.median([x["wall_s"] for x in runs[n]])) for n in runs}
    print(f"| whole run, wall s | {wall['old']:.1f} | | {wall['new']:.1f} | | {wall['new'] / wall['old']:.2f} |")
    print()
    # The load of a shared box can change between runs by more than a change makes; every run's own
    # ORB extraction median (code the two trees share, when they do) is a yardstick taken in that run
    print("| block / the same run's ORB extraction median | old | new | new/old |")
    print("|---|---|---|---|")
    for row in ROWS:
        if row == "orb_extraction":
            continue
        rel = {n: float(np.median([x["blocks"][row][0] / x["blocks"]["orb_extraction"][0] for x in runs[n]]))
               for n in runs}
        print(f"| {row} | {rel['old']:.3f} | {rel['new']:.3f} | {rel['new'] / rel['old']:.2f} |")
    rel = {n: float(np.median([(x["blocks"]["initial_pose_estimation"][0] + x["blocks"]["track_local_map"][0])
                               / x["blocks"]["orb_extraction"][0] for x in runs[n]])) for n in runs}
    print(f"| initial pose + local map | {rel['old']:.3f} | {rel['new']:.3f} | {rel['new'] / rel['old']:.2f} |")
    print()
    for n in ("old", "new"):
        print(f"{n}: ORB extraction = {med['orb_extraction'][n] / orb_ms:.2f} x cv2 ORB, tracking total = "
              f"{med['tracking_total'][n] / orb_ms:.2f} x cv2 ORB")
    for n in ("old", "new"):
        s = med["initial_pose_estimation"][n] + med["track_local_map"][n]
        verdict = "met" if s <= TARGET_RATIO * orb_ms else "NOT met"
        print(f"{n}: initial pose + local map = {s:.2f} ms = {s / orb_ms:.2f} x cv2 ORB "
              f"(target <= {TARGET_RATIO}: {verdict})")
    print()
    for n in ("old", "new"):
        x = runs[n]
        ate = [f"{a['ate_percent']:.3f}" if a["ate_percent"] is not None else "-" for a in x]
        print(f"{n}: tracked {[a['tracked'] for a in x]}, keyframes {[a['keyframes'] for a in x]}, "
              f"map points {[a['map_points'] for a in x]}, ATE % {ate}")
    ref = runs["old"][0]
    same = all(a["states"] == ref["states"] for a in runs["old"] + runs["new"])
    same_kf = all(a["kf_stamps"] == ref["kf_stamps"] for a in runs["old"] + runs["new"])
    print(f"per-frame tracking states identical in all runs: {same}; keyframes at the same frames: {same_kf}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
