"""Frames per second through the whole service pipeline (router, workers, mapper, tracker, API as
processes on loopback; `hetslam feed` at rate max) against the same frames in one process
(run_dataset, mode offline), with the ATE of both. Prints a table; never a timed test.

    python benchmarks/bench_pipeline.py [DATASET] [--frames 160] [--settings KITTI04-12] [--workers 2]

The two runs go one after the other (not side by side) so each has the machine to itself.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

REPO = Path(__file__).resolve().parents[1]
DEFAULT_DATASET = REPO.parent / "shared" / "datasets" / "kitti07-000-159"


def in_process(dataset: Path, out: Path, settings: str, frames: int) -> tuple[float, dict, int]:
    from hetslam.eval import evaluate
    from hetslam.system.run import run_dataset

    t0 = time.perf_counter()
    s = run_dataset(dataset, out, settings=settings, mode="offline", max_frames=frames, progress=False)
    wall = time.perf_counter() - t0
    return wall, evaluate(s.files["trajectory"], s.groundtruth), s.frames


def services(dataset: Path, work: Path, settings: str, frames: int, workers: int) -> tuple[float, dict, int, float]:
    import httpx

    from hetslam.eval import evaluate
    from hetslam.services.feed import feed
    from hetslam.services.topology import Topology

    t_up = time.perf_counter()
    with Topology(work, workers=workers, router_port=0, api_port=0, settings=settings) as topo:
        up_s = time.perf_counter() - t_up
        session = topo.session()
        try:
            summary = feed(session, str(dataset), "bench", rate="max", max_frames=frames)
        finally:
            session.close()
        time.sleep(1.0)
        traj = work / "bench.tum"
        traj.write_text(httpx.get(f"{topo.api_url}/runs/bench/trajectory", params={"format": "tum"}, timeout=30).text)
    return summary.wall_s, evaluate(traj, dataset / "groundtruth.txt"), summary.sent, up_s


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("dataset", nargs="?", default=str(DEFAULT_DATASET))
    p.add_argument("--frames", type=int, default=160)
    p.add_argument("--settings", default="KITTI04-12")
    p.add_argument("--workers", type=int, default=2)
    args = p.parse_args()
    dataset = Path(args.dataset)
    if not dataset.exists():
        print(f"dataset {dataset} not found (pass one; the default lives in ../shared)", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="bench-pipeline-") as tmp:
        w_in, ate_in, n_in = in_process(dataset, Path(tmp) / "inproc", args.settings, args.frames)
        w_sv, ate_sv, n_sv, up_s = services(dataset, Path(tmp) / "services", args.settings, args.frames, args.workers)
    print(f"\n{n_in} frames of {dataset.name}, settings {args.settings}, {os.cpu_count()} CPUs, {args.workers} workers\n")
    print("| pipeline | wall s | frames/s | ATE RMSE m | ATE % |")
    print("| --- | --- | --- | --- | --- |")
    print(f"| in-process (run_dataset, offline) | {w_in:.1f} | {n_in / w_in:.2f} | {ate_in['ate_rmse_m']:.4f} | {ate_in['ate_percent']:.3f} |")
    print(f"| services (feed --rate max) | {w_sv:.1f} | {n_sv / w_sv:.2f} | {ate_sv['ate_rmse_m']:.4f} | {ate_sv['ate_percent']:.3f} |")
    print(f"\nservices / in-process throughput: {(n_sv / w_sv) / (n_in / w_in):.2f}x; topology start-up {up_s:.1f} s (not counted)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
