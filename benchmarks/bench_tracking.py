"""Tracking and local-mapping speed on the real KITTI subset, printed in the layout of the paper's Table 1.

Runs the whole sequence in one process with the mapper running concurrently (as ORB-SLAM2's threads),
then prints per-block mean and median ms beside the paper's figures, and the median tracking time per
frame against the 60 ms target. Usage:

    .venv/bin/python benchmarks/bench_tracking.py [DATASET] [--settings KITTI04-12] [--mode offline|realtime|sync]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

from hetslam.system.outputs import timing_markdown
from hetslam.system.run import run_dataset

DEFAULT = Path(__file__).resolve().parents[1].parent / "shared" / "datasets" / "kitti07-000-159"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset", nargs="?", default=str(DEFAULT))
    ap.add_argument("--settings", default="KITTI04-12")
    ap.add_argument("--mode", default="offline", choices=["offline", "realtime", "sync"],
                    help="offline (default): mapper concurrent, keyframes wait for it; realtime; sync")
    ap.add_argument("--out", help="keep the run's outputs here")
    args = ap.parse_args()
    if not Path(args.dataset).exists():
        print(f"dataset not found: {args.dataset}", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="hetslam-bench-"))
    summary = run_dataset(args.dataset, out, settings=args.settings, mode=args.mode, progress=False)
    report = json.loads((out / "timing.json").read_text())
    print(timing_markdown(report))
    trk = report["tracking"]["tracking_total"]
    print(f"frames {summary.frames}, tracked {summary.tracked}, keyframes {summary.keyframes}, "
          f"map points {summary.map_points}, mode {args.mode}")
    print(f"median tracking time per frame: {trk['median_ms']:.1f} ms (target <= 60 ms: "
          f"{'met' if trk['median_ms'] <= 60 else 'NOT met'}), mean {trk['mean_ms']:.1f} ms")
    lm = report["local_mapping"]["local_mapping_total"]
    if lm["count"]:
        print(f"local mapping per keyframe: median {lm['median_ms']:.1f} ms, mean {lm['mean_ms']:.1f} ms")
    print(f"outputs: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
