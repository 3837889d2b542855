"""Local mapping's point work, former code vs array code on the same real map (KITTI 07, the first
FRAMES frames mapped in sync), interleaved rounds, medians, with the cv2 ORB yardstick.

Rows: the triangulation matcher per keyframe pair (the newest keyframe with each of its 10 best
covisibles: the former 8-nearest-descriptor search, the band search, the vocabulary-node search
local mapping uses), and the descriptor + normal/depth update of every map point (per point vs
Map.update_points).

    PYTHONPATH=$PWD/src .venv/bin/python benchmarks/bench_mapping_point_work.py [--frames 60] [--rounds 5]
"""

from __future__ import annotations

import argparse
import copy
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_tracking_blocks import DEFAULT, cv2_orb_ms  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset", nargs="?", default=str(DEFAULT))
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    from hetslam.errors import DegenerateGeometryError
    from hetslam.features.triangulation_search import search_for_triangulation, search_for_triangulation_knn
    from hetslam.geometry import fundamental_from_poses
    from hetslam.io import load_settings, open_dataset
    from hetslam.map.entities import KeypointsView
    from hetslam.map.persistence import load_map
    from hetslam.mapping.new_points import direct_index_nodes
    from hetslam.system.run import resolve_settings, run_dataset
    from hetslam.vocab.fileformat import load_default_vocabulary

    with tempfile.TemporaryDirectory(prefix="bench-point-work-") as tmp:
        run_dataset(args.dataset, Path(tmp) / "run", settings="KITTI04-12", mode="sync", progress=False,
                    max_frames=args.frames, loop_closing=False, save_map=Path(tmp) / "map.hsmap")
        the_map = load_map(Path(tmp) / "map.hsmap").map
    cam = load_settings(resolve_settings(Path(args.dataset), "KITTI04-12")).camera
    voc = load_default_vocabulary()
    pyr = the_map.pyramid
    kf = the_map.keyframes[max(the_map.keyframes)]
    calls = []
    for k2 in the_map.best_covisibles(kf.id, 10):
        kf2 = the_map.keyframes[k2]
        try:
            F12 = fundamental_from_poses(kf.T_cw, kf2.T_cw, cam.K)
        except DegenerateGeometryError:
            continue
        ep = cam.K @ (kf2.T_cw[:3, :3] @ kf.center + kf2.T_cw[:3, 3])
        calls.append(((KeypointsView(kf), KeypointsView(kf2), F12, ep[:2] / ep[2], pyr.level_sigma2, pyr.scale_factors,
                       kf.point_ids < 0, kf2.point_ids < 0), direct_index_nodes(kf, voc), direct_index_nodes(kf2, voc)))
    pids = sorted(the_map.points)

    def per_point(m):
        for p in pids:
            m.update_normal_and_depth(p)
            m.update_descriptor(p)

    rows = {
        "triangulation matcher, former 8-nearest (ms per KF pair)": ("tri", lambda c: search_for_triangulation_knn(*c[0])),
        "triangulation matcher, band (ms per KF pair)": ("tri", lambda c: search_for_triangulation(*c[0])),
        "triangulation matcher, vocabulary nodes (ms per KF pair)":
            ("tri", lambda c: search_for_triangulation(*c[0], nn_ratio=None, nodes1=c[1], nodes2=c[2])),
        f"descriptor + normal of {len(pids)} points, per point (ms)": ("upd", per_point),
        f"descriptor + normal of {len(pids)} points, update_points (ms)": ("upd", lambda m: m.update_points(pids)),
    }
    times = {r: [] for r in rows}
    pairs = {}
    orb = []
    for r in range(args.rounds):
        order = list(rows) if r % 2 == 0 else list(reversed(rows))
        for name in order:
            kind, fn = rows[name]
            if kind == "tri":
                t0 = time.perf_counter()
                n = sum(len(fn(c)) for c in calls)
                times[name].append((time.perf_counter() - t0) * 1e3 / len(calls))
                pairs[name] = n
            else:
                m = copy.deepcopy(the_map)
                t0 = time.perf_counter()
                fn(m)
                times[name].append((time.perf_counter() - t0) * 1e3)
        orb.append(cv2_orb_ms(args.dataset, repeat=10))
    print(f"{args.frames} frames mapped: {len(the_map.keyframes)} keyframes, {len(pids)} points; {len(calls)} keyframe pairs; "
          f"{args.rounds} interleaved rounds; cv2 ORB yardstick {np.median(orb):.2f} ms (median)\n")
    print("| row | median | / yardstick | matches |")
    print("|---|---:|---:|---:|")
    for name in rows:
        med = float(np.median(times[name]))
        print(f"| {name} | {med:.2f} | {med / np.median(orb):.3f} | {pairs.get(name, '')} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
