"""Real time, before and after: the Table-1 layout offline, and live runs (frames taken / dropped).

For each source tree (an older commit, exported with git archive, and this checkout) and each
sequence (the KITTI 07 subset, 1226x370 at 10 fps; a simulator scenario, 640x480 at 30 fps, rendered
once), in alternating order per round:
- offline: `run_dataset(mode="offline")`: the Table-1 means of tracking and local mapping, the whole
  run's wall time and realtime factor (video duration / wall), ATE;
- live: the sequence released at its timestamps by this checkout's hetslam.system.live (loaded by file
  path, so an older tree is driven the same way), its SlamSystem in "realtime" mode (the tracker never
  waits for the mapper; "live" is that mode plus this pacing): frames taken, dropped, tracked OK
  (not dropped, not lost), ATE over the tracked frames.
Each round also times cv2.ORB_create(2000, 1.2, 8).detectAndCompute on the first KITTI frame, the
yardstick for the machine's speed in that minute. Every run is a child process with its tree first
on PYTHONPATH.

    PYTHONPATH=$PWD/src .venv/bin/python benchmarks/bench_realtime.py --old 101d6e2 [--rounds 1]
        [--sim orbit] [--only kitti|sim]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_tracking_blocks import DEFAULT, cv2_orb_ms, export_tree  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
LIVE_PY = ROOT / "src" / "hetslam" / "system" / "live.py"
BLOCKS = [("tracking", "orb_extraction"), ("tracking", "initial_pose_estimation"), ("tracking", "track_local_map"),
          ("tracking", "tracking_total"), ("local_mapping", "new_keyframe_processing"),
          ("local_mapping", "map_point_culling_new_points"), ("local_mapping", "local_ba"),
          ("local_mapping", "keyframe_culling"), ("local_mapping", "local_mapping_total"),
          ("loop_closing", "loop_closing_total")]

RUNNER = r"""
import importlib.util, json, sys, time
from pathlib import Path
import numpy as np
kind, dataset, out, settings, live_py = sys.argv[1], sys.argv[2], Path(sys.argv[3]), sys.argv[4] or None, sys.argv[5]
from hetslam.eval import evaluate

def ate(traj, gt):
    try:
        return evaluate(traj, gt)["ate_percent"]
    except Exception:
        return None

t0 = time.perf_counter()
if kind == "offline":
    from hetslam.system.run import run_dataset
    s = run_dataset(dataset, out, settings=settings, mode="offline", progress=False)
    wall = time.perf_counter() - t0
    timing = json.loads((out / "timing.json").read_text())
    print(json.dumps({"wall_s": wall, "tracked": s.tracked, "frames": s.frames, "keyframes": s.keyframes,
                      "ate_percent": ate(out / "trajectory.tum", s.groundtruth), "timing": timing}))
    sys.exit(0)
spec = importlib.util.spec_from_file_location("hetslam_bench_live", live_py)
live = importlib.util.module_from_spec(spec)
sys.modules[spec.name] = live  # its dataclasses look their module up there
spec.loader.exec_module(live)
from hetslam.io import load_settings, open_dataset
from hetslam.system.outputs import write_outputs
from hetslam.system.run import resolve_settings
from hetslam.system.slam import SlamSystem
ds = open_dataset(dataset)
cfg = load_settings(resolve_settings(Path(dataset), settings)).with_image_size(*ds.image_size)
system = SlamSystem(cfg, run=Path(dataset).name, mode="realtime")
taken = dropped = ok = 0
t0 = time.perf_counter()
for frame, events in live.LiveCamera(iter(ds)):
    drops = [e for e in events if isinstance(e, live.DroppedFrame)]
    dropped += len(drops)
    if hasattr(system, "record_dropped"):
        for d in drops:
            system.record_dropped(d.index, d.timestamp, d.reason)
    if frame is None:
        continue
    taken += 1
    ok += system.process(frame.index, frame.timestamp, frame.image).state.value == "OK"
system.finish()
wall = time.perf_counter() - t0
system.close()
write_outputs(out, system)
kfs = len(system.mapper.map.keyframes)
print(json.dumps({"wall_s": wall, "taken": taken, "dropped": dropped, "tracked_ok": ok, "frames": taken + dropped,
                  "keyframes": kfs, "ate_percent": ate(out / "trajectory.tum", ds.groundtruth_path)}))
"""


def run(src: Path, kind: str, dataset: Path, settings: str, work: Path) -> dict:
    out = Path(tempfile.mkdtemp(prefix=f"{kind}-", dir=work))
    env = dict(os.environ, PYTHONPATH=str(src))
    proc = subprocess.run([sys.executable, "-c", RUNNER, kind, str(dataset), str(out), settings, str(LIVE_PY)],
                          env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"{kind} run of {dataset.name} with {src} failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def cpu_model() -> str:
    try:
        for line in subprocess.run(["lscpu"], capture_output=True, text=True).stdout.splitlines():
            if line.startswith("Model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def med(values):
    vals = [v for v in values if v is not None]
    return float(np.median(vals)) if vals else None


def fmt(v, nd=1):
    return "-" if v is None else f"{v:.{nd}f}"


def report(name: str, runs: dict, old: str) -> None:
    print(f"\n## {name}\n")
    print("| block (mean ms; tracking per frame, mapping per keyframe) | old | new | new/old |")
    print("|---|---:|---:|---:|")
    for section, row in BLOCKS:
        v = {t: med([(r["timing"].get(section, {}).get(row) or {}).get("mean_ms") for r in runs[t]["offline"]])
             for t in runs}
        ratio = v["new"] / v["old"] if v["old"] and v["new"] else None
        print(f"| {section} / {row} | {fmt(v['old'])} | {fmt(v['new'])} | {fmt(ratio, 2)} |")
    for label, get in (("offline: whole run, wall s", lambda r: r["wall_s"]),
                       ("offline: realtime factor (video / wall; >= 1 keeps up)",
                        lambda r: r["timing"]["throughput"].get("realtime_factor") if "throughput" in r["timing"] else None),
                       ("offline: keyframes", lambda r: r["keyframes"]),
                       ("offline: tracked frames", lambda r: r["tracked"]),
                       ("offline: ATE % of path", lambda r: r["ate_percent"])):
        v = {t: med([get(r) for r in runs[t]["offline"]]) for t in runs}
        print(f"| {label} | {fmt(v['old'], 2)} | {fmt(v['new'], 2)} | |")
    n = runs["new"]["live"][0]["frames"]
    for label, key in (("live: frames taken", "taken"), ("live: frames dropped", "dropped"),
                       (f"live: tracked OK (of {n}; not dropped, not lost)", "tracked_ok"),
                       ("live: keyframes", "keyframes"), ("live: ATE % of path (tracked frames)", "ate_percent"),
                       ("live: wall s (video, then the mapper's last keyframes)", "wall_s")):
        v = {t: med([r[key] for r in runs[t]["live"]]) for t in runs}
        print(f"| {label} | {fmt(v['old'], 2)} | {fmt(v['new'], 2)} | |")
    print(f"\n(old = {old}, new = working tree; medians over rounds)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--old", required=True, help="git commit (or ref) of the old code")
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--kitti", default=str(DEFAULT), help="KITTI subset folder")
    ap.add_argument("--sim", default="orbit", help="simulator scenario (640x480, 30 fps)")
    ap.add_argument("--only", choices=["kitti", "sim"])
    ap.add_argument("--live-only", action="store_true", help="only the live runs (each run's outcome printed)")
    args = ap.parse_args()
    if not Path(args.kitti).exists():
        print(f"dataset not found: {args.kitti}", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="bench-realtime-") as tmp:
        work = Path(tmp)
        trees = {"old": export_tree(args.old, Path(tempfile.mkdtemp(dir=work))), "new": ROOT / "src"}
        sequences = {}
        if args.only != "sim":
            sequences[f"KITTI 07 frames 0-159 (1226x370, 10 fps)"] = (Path(args.kitti), "KITTI04-12")
        if args.only != "kitti":
            from hetslam.sim import render_scenario

            seq = render_scenario(args.sim, work / f"sim-{args.sim}")
            sequences[f"simulator '{args.sim}' (640x480, 30 fps)"] = (seq, "")
        results = {name: {t: {"offline": [], "live": []} for t in trees} for name in sequences}
        orb = []
        for r in range(args.rounds):
            for name, (path, settings) in sequences.items():
                for t in (("old", "new") if r % 2 == 0 else ("new", "old")):
                    for kind in (("live",) if args.live_only else ("offline", "live")):
                        res = run(trees[t], kind, path, settings, work)
                        results[name][t][kind].append(res)
                        print(f"round {r + 1} {name} {t} {kind}: wall {res['wall_s']:.1f} s"
                              + (f", taken {res['taken']} dropped {res['dropped']} OK {res['tracked_ok']}, "
                                 f"keyframes {res['keyframes']}, ATE % {res['ate_percent']}"
                                 if kind == "live" else ""), file=sys.stderr)
            orb.append(cv2_orb_ms(args.kitti))
    print(f"# Real time before and after ({cpu_model()}, {os.cpu_count()} cores)\n")
    print(f"cv2 ORB 2000/1.2/8 on the first KITTI frame (yardstick): {float(np.median(orb)):.2f} ms")
    if args.live_only:
        return 0  # the per-run lines above are the result
    for name in sequences:
        report(name, results[name], args.old)
    return 0


if __name__ == "__main__":
    sys.exit(main())
