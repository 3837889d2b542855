"""Tracking time with the rerun viewer recording (`hetslam run --rerun-save`) on versus off.

Runs `hetslam run DATASET` in a subprocess per round and setting, alternating the order (off/on,
on/off, ...), and reads each run's timing.json: the median and mean of tracking_total (per frame,
without waiting for the mapper) and the run's wall time (first frame to the mapper's end). Each
round also times the yardstick, cv2.ORB_create(2000, 1.2, 8).detectAndCompute on the first frame.
Prints medians over rounds, the on/off ratios (goal: tracking within 5 %), the viewer's drop counts,
the recording's size, and lscpu's model name. The tracker's own orb_extraction median is printed per
run too: a pure compute block, it shows how much CPU the box left each run (other jobs share it).

    PYTHONPATH=$PWD/src .venv/bin/python benchmarks/bench_viewer.py [--rounds 3] [--mode offline|sync]
        [--frames N] [--viewer-priority idle|nice|normal] [DATASET]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_tracking_blocks import DEFAULT, cv2_orb_ms  # noqa: E402  the yardstick, timed as the tracker runs it


def cpu_model() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
        m = re.search(r"Model name:\s*(.+)", out)
        return m.group(1).strip() if m else "unknown"
    except OSError:
        return "unknown (no lscpu)"


def run_once(dataset: str, work: Path, mode: str, frames: int, record: bool, priority: str = "idle") -> dict:
    out = Path(tempfile.mkdtemp(prefix="rec-" if record else "plain-", dir=work))
    cmd = [sys.executable, "-m", "hetslam.cli", "run", dataset, "--settings", "KITTI04-12", "--out", str(out),
           "--mode", mode, "--accel", "numpy", "--no-progress"]
    cmd += ["--max-frames", str(frames)] if frames else []
    rrd = out / "run.rrd"
    cmd += ["--rerun-save", str(rrd), "--viewer-priority", priority] if record else []
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ))
    cmd_s = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{proc.stderr[-3000:]}")
    timing = json.loads((out / "timing.json").read_text())
    total = timing["tracking"]["tracking_total"]
    dropped = re.search(r"viewer: dropped (\d+) frame and (\d+) map items", proc.stderr)
    cpu = re.search(r"([\d.]+) ms CPU per frame in the viewer's process", proc.stderr)
    return {"median_ms": total["median_ms"], "mean_ms": total["mean_ms"], "wall_s": timing["throughput"]["wall_s"],
            "orb_ms": timing["tracking"]["orb_extraction"]["median_ms"],
            "cmd_s": cmd_s, "rrd_mb": rrd.stat().st_size / 1e6 if record else 0.0,
            "dropped": (int(dropped.group(1)), int(dropped.group(2))) if dropped else (0, 0),
            "viewer_cpu_ms": float(cpu.group(1)) if cpu else 0.0}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset", nargs="?", default=str(DEFAULT))
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--mode", default="offline", choices=["offline", "sync", "realtime"])
    ap.add_argument("--frames", type=int, default=0, help="first N frames only (0: all)")
    ap.add_argument("--viewer-priority", default="idle", choices=["idle", "nice", "normal"],
                    help="the recorded runs' --viewer-priority (default idle, the run's default)")
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="bench-viewer-"))
    runs: dict[bool, list[dict]] = {False: [], True: []}
    yard = []
    for r in range(args.rounds):
        yard.append(cv2_orb_ms(args.dataset))
        for record in ((False, True) if r % 2 == 0 else (True, False)):
            res = run_once(args.dataset, work, args.mode, args.frames, record, args.viewer_priority)
            runs[record].append(res)
            print(f"round {r + 1} {'on ' if record else 'off'}: tracking median {res['median_ms']:.1f} ms, "
                  f"mean {res['mean_ms']:.1f} ms, wall {res['wall_s']:.1f} s", file=sys.stderr, flush=True)

    def med(record: bool, key: str) -> float:
        return float(np.median([x[key] for x in runs[record]]))

    print(f"\n## --rerun-save on vs off: {Path(args.dataset).name}, mode {args.mode}, {args.rounds} rounds "
          f"(interleaved), viewer priority {args.viewer_priority}, {cpu_model()}\n")
    print("| measure (median over rounds) | off | on | on / off |")
    print("|---|---:|---:|---:|")
    for key, label, unit in (("median_ms", "tracking_total, per-run median", "ms"),
                             ("orb_ms", "orb_extraction (in-run CPU availability), per-run median", "ms"),
                             ("mean_ms", "tracking_total, per-run mean", "ms"),
                             ("wall_s", "run wall time (first frame to mapper end)", "s")):
        off, on = med(False, key), med(True, key)
        print(f"| {label} | {off:.2f} {unit} | {on:.2f} {unit} | {on / off:.3f} |")
    # the box is shared: load drifts between rounds more than between a round's two runs, so the
    # ratio of each round's pair, then their median, is the steadier figure
    pair = [on["median_ms"] / off["median_ms"] for off, on in zip(runs[False], runs[True])]
    print(f"| tracking_total median, on / off per round, median of rounds | | | {float(np.median(pair)):.3f} |")
    y = float(np.median(yard))
    print(f"| yardstick cv2 ORB(2000, 1.2, 8) on frame 0 | {y:.2f} ms | | |")
    print(f"| tracking_total median / yardstick | {med(False, 'median_ms') / y:.2f} | "
          f"{med(True, 'median_ms') / y:.2f} | |")
    drops = [x["dropped"] for x in runs[True]]
    print(f"\nviewer process CPU per frame (median of recorded runs; all its threads, rerun's included): {med(True, 'viewer_cpu_ms'):.2f} ms")
    print(f"\nviewer drops per recorded run (frames, map items): {drops}; recording size "
          f"{med(True, 'rrd_mb'):.1f} MB (median)")
    print("orb_extraction per round off:", [round(x["orb_ms"], 1) for x in runs[False]],
          " on:", [round(x["orb_ms"], 1) for x in runs[True]])
    print("per round off:", [round(x["median_ms"], 1) for x in runs[False]],
          " on:", [round(x["median_ms"], 1) for x in runs[True]], " on/off:", [round(r, 3) for r in pair],
          " yardstick:", [round(v, 2) for v in yard])
    return 0


if __name__ == "__main__":
    sys.exit(main())
