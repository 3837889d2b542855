"""Files a run leaves in its output folder: trajectories, map, states, and the Table-1 timing report."""

from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path

import numpy as np

from hetslam.io.ply import write_ply
from hetslam.io.trajectory import write_trajectory

TRACKING_BLOCKS = [
    ("map_update_replay", "Map Updates Applied to the Replica (no ORB-SLAM2 counterpart)"),
    ("orb_extraction", "ORB Extraction"),
    ("initial_pose_estimation", "Initial Pose Estimation"),
    ("track_local_map", "Track Local Map / KeyFrame Decision"),
    ("tracking_total", "Total (ms)"),
]
MAPPING_BLOCKS = [
    ("new_keyframe_processing", "New KeyFrame Processing"),
    ("map_point_culling_new_points", "MapPoints Culling / New Points Creation"),
    ("local_ba", "Local BA"),
    ("keyframe_culling", "KeyFrame Culling"),
    ("local_mapping_total", "Total (ms)"),
]
# Loop closing per keyframe (ORB-SLAM2 LoopClosing::Run). The paper gives one figure for the three blocks
# together (3.80 ms); each block's mean is over the keyframes that ran it (Compute Sim3 only with consistent
# candidates, Loop Correction and the global BA only for accepted loops). The keyframe's bag of words is
# timed apart: ORB-SLAM2 computes it before loop closing (Tracking / LocalMapping::ProcessNewKeyFrame).
LOOP_BLOCKS = [
    ("keyframe_bow", "KeyFrame BoW (ORB-SLAM2: in tracking / local mapping; not in the row)"),
    ("candidate_detection", "Candidate Detection"),
    ("compute_sim3", "Compute Sim3"),
    ("loop_correction", "Loop Correction (fusion + essential graph)"),
    ("global_ba", "Global BA (after a loop; not in the paper's row)"),
    ("loop_closing_total", "Total (ms, without the global BA)"),
]
# The paper's Table 1 (ORB-SLAM2 on TUM1, Intel i5 laptop), shown beside ours for reference.
PAPER_TABLE1_LAPTOP = {
    "orb_extraction": 19.58, "initial_pose_estimation": 26.03, "track_local_map": 6.42, "tracking_total": 52.03,
    "new_keyframe_processing": 16.87, "map_point_culling_new_points": 103.31, "local_ba": 156.45,
    "keyframe_culling": 6.97, "local_mapping_total": 283.60,
    "loop_closing_total": 3.80,  # "Candidate Detection - Compute Sim3 - Loop Corrector", one figure
}


def summarize(samples: list[dict[str, float]], keys: list[str]) -> dict[str, dict[str, float]]:
    out = {}
    for k in keys:
        vals = np.array([s[k] for s in samples if k in s])
        out[k] = ({"mean_ms": float(vals.mean()), "median_ms": float(np.median(vals)), "count": int(len(vals))}
                  if len(vals) else {"mean_ms": None, "median_ms": None, "count": 0})  # JSON has no NaN
    return out


def throughput(timestamps: np.ndarray, wall_s: float | None) -> dict:
    """frames, wall_s, fps and realtime_factor (the video's duration / wall time; >= 1 keeps up with
    the camera). The video lasts from its first frame to one median frame interval past its last."""
    stamps = np.asarray(timestamps, np.float64)
    n = len(stamps)
    duration = float(stamps[-1] - stamps[0] + np.median(np.diff(stamps))) if n > 1 else None
    ok = wall_s is not None and wall_s > 0
    return {"frames": n, "wall_s": wall_s, "video_s": duration, "fps": n / wall_s if ok else None,
            "realtime_factor": duration / wall_s if ok and duration is not None else None}


def live_summary(records) -> dict:
    """Frames a live run released, the tracker took, and dropped (a newer frame replaced them)."""
    states = [r.state for r in records]
    dropped = states.count("DROPPED")
    return {"released": len(states), "taken": len(states) - dropped, "dropped": dropped,
            "tracked_ok": states.count("OK")}


def timing_report(tracking: list[dict[str, float]], mapping: list[dict[str, float]],
                  loop_closing: list[dict[str, float]] | None = None, run_throughput: dict | None = None) -> dict:
    report = {
        "tracking": summarize(tracking, [k for k, _ in TRACKING_BLOCKS]),
        "local_mapping": summarize(mapping, [k for k, _ in MAPPING_BLOCKS]),
        "waiting_for_mapper": summarize(tracking, ["waiting_for_mapper"])["waiting_for_mapper"],
        "paper_table1_laptop_mean_ms": PAPER_TABLE1_LAPTOP,
    }
    if loop_closing is not None:
        report["loop_closing"] = summarize(loop_closing, [k for k, _ in LOOP_BLOCKS])
    if run_throughput is not None:
        report["throughput"] = run_throughput
    return report


def timing_markdown(report: dict) -> str:
    lines = ["# Per-block timing (layout of the paper's Table 1)", "",
             "| thread | block | mean ms | median ms | n | paper (i5 laptop, mean ms) |",
             "| --- | --- | ---: | ---: | ---: | ---: |"]
    sections = [("Tracking", TRACKING_BLOCKS, "tracking"), ("Local Mapping", MAPPING_BLOCKS, "local_mapping")]
    if "loop_closing" in report:
        sections.append(("Loop Closing", LOOP_BLOCKS, "loop_closing"))
    for thread, blocks, key in sections:
        for k, label in blocks:
            s = report[key][k]
            paper = PAPER_TABLE1_LAPTOP.get(k)
            mean, median = (("-", "-") if not s["count"] else (f"{s['mean_ms']:.2f}", f"{s['median_ms']:.2f}"))
            lines.append(f"| {thread} | {label} | {mean} | {median} | {s['count']} | "
                         f"{'' if paper is None else f'{paper:.2f}'} |")
    w = report.get("waiting_for_mapper")
    if w and w["count"]:
        lines += ["", f"Frames also waited for a busy mapper before inserting a keyframe (offline mode, not counted "
                      f"above): mean {w['mean_ms']:.2f} ms, median {w['median_ms']:.2f} ms per frame."]
    orb = report.get("accel", {}).get("orb_extract")
    if orb:
        dev = f" ({orb['device']})" if orb["device"] else ""
        lines += ["", f"ORB extraction ran on {orb['backend']}{dev} (--accel {orb['requested']}: {orb['why']})."
                      + (f" Fell back to the reference: {orb['fallback']}." if orb.get("fallback") else "")]
    n_int = report.get("local_ba_interrupted")
    if n_int:
        lines += ["", f"Local BA was skipped or stopped early for {n_int} keyframes: another keyframe arrived or "
                      "the tracker wanted one (ORB-SLAM2's InterruptBA)."]
    live = report.get("live")
    if live:
        lines += ["", f"Live input: {live['released']} frames released at their timestamps, {live['taken']} taken by "
                      f"the tracker, {live['dropped']} dropped (a newer frame arrived first), {live['tracked_ok']} "
                      "tracked OK."]
    t = report.get("throughput")
    if t and t["fps"] is not None:
        rt = "" if t["realtime_factor"] is None else (f", {t['video_s']:.1f} s of video: realtime factor "
                                                       f"{t['realtime_factor']:.2f} (>= 1 keeps up with the camera)")
        lines += ["", f"Throughput: {t['frames']} frames in {t['wall_s']:.1f} s, {t['fps']:.2f} frames/s{rt}."]
    return "\n".join(lines) + "\n"


def write_states(path: Path, records) -> None:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["frame", "timestamp", "state", "tracked_points", "reason"])
        for r in records:
            w.writerow([r.index, f"{r.timestamp:.6f}", r.state, r.n_tracked, r.reason])


def _plain(o):
    """numpy scalars in JSON records as Python numbers."""
    return o.item() if hasattr(o, "item") else str(o)


def write_outputs(out: Path, system) -> dict[str, Path]:
    out.mkdir(parents=True, exist_ok=True)
    stamps, poses = system.frame_poses()
    kf_stamps, kf_poses = system.keyframe_poses()
    files = {
        "trajectory": write_trajectory(out / "trajectory.tum", stamps, poses, "tum"),
        "keyframes": write_trajectory(out / "keyframes.tum", kf_stamps, kf_poses, "tum"),
    }
    write_ply(out / "map.ply", *system.map_points())
    files["map"] = out / "map.ply"
    write_states(out / "states.csv", system.records)
    files["states"] = out / "states.csv"
    lc = getattr(system.mapper, "loop_closer", None)
    report = timing_report([r.timings_ms for r in system.records], system.mapper.timings,
                           lc.timings if lc is not None else None,
                           throughput([r.timestamp for r in system.records], system.wall_s))
    report["accel"] = {"orb_extract": dict(system.tracker.orb_choice.as_dict(),
                                           fallback=system.tracker.extractor.fallback or system.tracker.init_extractor.fallback)}
    report["local_ba_interrupted"] = getattr(system.mapper, "interrupted_ba", 0)
    if getattr(system, "mode", "") == "live":
        report["live"] = live_summary(system.records)
    (out / "timing.json").write_text(json.dumps(report, indent=2))
    if lc is not None:
        (out / "loops.json").write_text(json.dumps([dataclasses.asdict(r) for r in lc.loops], indent=2, default=_plain))
        files["loops"] = out / "loops.json"
    reloc = getattr(system, "relocalizer", None)
    if reloc is not None:
        (out / "relocalization.json").write_text(json.dumps([dataclasses.asdict(a) for a in reloc.attempts], indent=2, default=_plain))
        files["relocalization"] = out / "relocalization.json"
    (out / "timing.md").write_text(timing_markdown(report))
    files["timing"] = out / "timing.md"
    return files
