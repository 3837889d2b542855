"""Local bundle adjustment, old tree vs this checkout, on the identical problems of one real KITTI run.

Step 1 (record, once): the whole sequence runs in sync mode in a child process with the OLD tree
first on PYTHONPATH; every local BA of the local mapper is recorded: the arguments bundle_adjust
received (poses, fixed, points, obs, K, iterations) and, for every --map-every'th keyframe, a pickle
of the whole map before optimize_map (so the map glue - gathering and writing back - is timed too).
Step 2 (time): per round, in alternating order, the old and the new code solve every recorded
problem; the old modules come from `git show OLD:...` loaded under other names beside this tree's.
Each round also times cv2.ORB_create(2000, 1.2, 8).detectAndCompute on the first frame (yardstick).
Prints ms per problem (median over rounds, then mean and median over problems), new/old ratios, and
how far the new results are from the old ones (pose translation/rotation, points, outlier sets).

    PYTHONPATH=$PWD/src .venv/bin/python benchmarks/bench_local_ba.py --old 101d6e2 [--rounds 3]
        [--record-dir DIR] [--map-every 5] [--frames N] [--solver gtsam|schur] [DATASET]

--solver: the new tree's bundle_adjust / optimize_map solver (default: its own default); the old
tree runs as it is.

--record-dir keeps the recording (and reuses one that is there): recording takes one whole run.
"""

from __future__ import annotations

import argparse
import functools
import gc
import importlib.util
import os

# as hetslam/__init__.py sets it for every run; here numpy is loaded before hetslam, and the
# multi-threaded OpenBLAS on this 2-core box makes small dense products many times slower
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
import pickle
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_tracking_blocks import DEFAULT, ROOT, cv2_orb_ms  # noqa: E402

# The recording run: wraps the local mapper's optimize_map and map/bundle.py's bundle_adjust.
RECORDER = r"""
import pickle, sys
from pathlib import Path
import hetslam.map.bundle as mb
import hetslam.mapping.local_mapper as lm
from hetslam.system.run import run_dataset
dataset, out, frames, map_every = sys.argv[1], Path(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
state = {"n": 0, "inside": False}
orig_opt, orig_ba = lm.optimize_map, mb.bundle_adjust
def ba(poses, fixed, points, obs, K, **kw):
    if state["inside"]:
        with open(out / f"ba_{state['n']:04d}.pkl", "wb") as f:
            pickle.dump({"poses": poses, "fixed": set(fixed), "points": points, "obs": obs, "K": K, "kw": kw}, f)
    return orig_ba(poses, fixed, points, obs, K, **kw)
def opt(the_map, camera, fixed, iterations, kf_subset=None, **kw):
    if state["n"] % map_every == 0:
        with open(out / f"map_{state['n']:04d}.pkl", "wb") as f:
            pickle.dump({"map": the_map, "camera": camera, "fixed": set(fixed), "iterations": iterations,
                         "kf_subset": list(kf_subset), "kw": kw}, f)
    state["inside"] = True
    try:
        return orig_opt(the_map, camera, fixed, iterations, kf_subset=kf_subset, **kw)
    finally:
        state["inside"] = False
        state["n"] += 1
mb.bundle_adjust, lm.optimize_map = ba, opt
s = run_dataset(dataset, out / "run", settings="KITTI04-12", mode="sync", progress=False, max_frames=frames or None)
print(state["n"], s.keyframes)
"""


def export_old(ref: str, dest: Path) -> Path:
    """src/ of ref under dest (git archive)."""
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", ref, "src"], check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
    return dest / "src"


def record(old_src: Path, dataset: str, rec: Path, frames: int, map_every: int) -> None:
    env = dict(os.environ, PYTHONPATH=str(old_src))
    proc = subprocess.run([sys.executable, "-c", RECORDER, dataset, str(rec), str(frames), str(map_every)], env=env,
                          capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"recording run failed:\n{proc.stderr[-3000:]}")
    print(f"recorded {proc.stdout.split()[0]} local BAs ({proc.stdout.split()[1]} keyframes at the end)", file=sys.stderr)


def load_module(name: str, path: Path):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


def load_trees(old_ref: str, work: Path, solver: str | None = None):
    """(old, new) pairs of (bundle_adjust, optimize_map): the old ones from git show OLD:..., loaded
    under other module names beside this checkout's hetslam (the rest of hetslam is shared)."""
    import hetslam.map.bundle as new_map
    import hetslam.optimize.bundle as new_opt

    mods = {}
    for name, rel in (("old_optimize_bundle", "src/hetslam/optimize/bundle.py"),
                      ("old_map_bundle", "src/hetslam/map/bundle.py")):
        text = subprocess.run(["git", "-C", str(ROOT), "show", f"{old_ref}:{rel}"], check=True, capture_output=True,
                              text=True).stdout
        path = work / f"{name}.py"
        path.write_text(text)
        mods[name] = load_module(name, path)
    mods["old_map_bundle"].bundle_adjust = mods["old_optimize_bundle"].bundle_adjust  # its own BA, not ours
    new = (new_opt.bundle_adjust, new_map.optimize_map)
    if solver:
        new = tuple(functools.partial(f, solver=solver) for f in new)
    return {"old": (mods["old_optimize_bundle"].bundle_adjust, mods["old_map_bundle"].optimize_map), "new": new}


def rot_deg(Ra, Rb) -> float:
    c = (np.trace(Ra @ Rb.T) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def ba_diff(a, b) -> dict:
    """How far result b is from result a (BAResult of both trees)."""
    dt = max(float(np.linalg.norm(np.linalg.inv(a.poses[k])[:3, 3] - np.linalg.inv(b.poses[k])[:3, 3]))
             for k in a.poses)
    dr = max(rot_deg(a.poses[k][:3, :3], b.poses[k][:3, :3]) for k in a.poses)
    dp = max(float(np.linalg.norm(a.points[p] - b.points[p])) for p in a.points)
    return {"pose_t": dt, "pose_r": dr, "point": dp, "outliers_differ": int((a.outlier_obs != b.outlier_obs).sum()),
            "n_obs": len(a.outlier_obs), "n_outliers": int(a.outlier_obs.sum())}


def map_diff(ma, mb, local) -> dict:
    """How far map mb (after the new optimize_map) is from ma (after the old one)."""
    ks = [k for k in local if k in ma.keyframes]
    dt = max(float(np.linalg.norm(ma.keyframes[k].center - mb.keyframes[k].center)) for k in ks)
    dr = max(rot_deg(ma.keyframes[k].T_cw[:3, :3], mb.keyframes[k].T_cw[:3, :3]) for k in ks)
    common = set(ma.points) & set(mb.points)
    dp = max((float(np.linalg.norm(ma.points[p].pos - mb.points[p].pos)) for p in common), default=0.0)
    dn = max((float(np.linalg.norm(ma.points[p].normal - mb.points[p].normal)) for p in common), default=0.0)
    dd = max((abs(ma.points[p].max_dist - mb.points[p].max_dist) / max(ma.points[p].max_dist, 1e-12) for p in common),
             default=0.0)
    obs_a = {(p, k) for p in ma.points for k in ma.points[p].observations}
    obs_b = {(p, k) for p in mb.points for k in mb.points[p].observations}
    return {"pose_t": dt, "pose_r": dr, "point": dp, "normal": dn, "max_dist_rel": dd,
            "points_differ": len(set(ma.points) ^ set(mb.points)), "obs_differ": len(obs_a ^ obs_b)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset", nargs="?", default=str(DEFAULT))
    ap.add_argument("--old", required=True, help="git commit (or ref) of the old code")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--record-dir", default="", help="keep the recording here (reused when it is there)")
    ap.add_argument("--map-every", type=int, default=5, help="pickle the whole map for every N-th local BA")
    ap.add_argument("--frames", type=int, default=0, help="first N frames only (0: all)")
    ap.add_argument("--solver", default="", help="the new tree's solver (gtsam | schur; default: its default)")
    args = ap.parse_args()
    if not Path(args.dataset).exists():
        print(f"dataset not found: {args.dataset}", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="bench-local-ba-") as tmp:
        work = Path(tmp)
        rec = Path(args.record_dir) if args.record_dir else work / "rec"
        if not sorted(rec.glob("ba_*.pkl")):
            rec.mkdir(parents=True, exist_ok=True)
            old_src = export_old(args.old, Path(tempfile.mkdtemp(dir=work)))
            record(old_src, args.dataset, rec, args.frames, args.map_every)
        trees = load_trees(args.old, work, args.solver or None)
        ba_files, map_files = sorted(rec.glob("ba_*.pkl")), sorted(rec.glob("map_*.pkl"))
        problems = [pickle.loads(f.read_bytes()) for f in ba_files]
        # The recording held here is millions of objects that a run never has: keep the cyclic GC off
        # them (gc.freeze) and collect before each timed call, so neither tree pays for the bench's heap.
        gc.collect()
        gc.freeze()
        ba_ms = {n: np.zeros((args.rounds, len(problems))) for n in trees}
        map_ms = {n: np.zeros((args.rounds, len(map_files))) for n in trees}
        ba_res, map_res, orb = {}, {}, []
        for r in range(args.rounds):
            order = ("old", "new") if r % 2 == 0 else ("new", "old")
            for i, d in enumerate(problems):
                for n in order:
                    gc.collect()
                    t = time.perf_counter()
                    ba_res[n, i] = trees[n][0](d["poses"], d["fixed"], d["points"], d["obs"], d["K"], **d["kw"])
                    ba_ms[n][r, i] = (time.perf_counter() - t) * 1e3
            for i, f in enumerate(map_files):
                blob = f.read_bytes()
                for n in order:
                    d = pickle.loads(blob)  # a fresh copy of the map for each tree; not timed
                    gc.collect()
                    t = time.perf_counter()
                    trees[n][1](d["map"], d["camera"], d["fixed"], d["iterations"], kf_subset=d["kf_subset"], **d["kw"])
                    map_ms[n][r, i] = (time.perf_counter() - t) * 1e3
                    if r == args.rounds - 1:
                        map_res[n, i] = (d["map"], d["kf_subset"])
                if r == args.rounds - 1:
                    map_res[i] = map_diff(map_res["old", i][0], map_res["new", i][0], map_res["old", i][1])
                    del map_res["old", i], map_res["new", i]
            orb.append(cv2_orb_ms(args.dataset))
            print(f"round {r + 1}: bundle_adjust old {ba_ms['old'][r].mean():.1f} new {ba_ms['new'][r].mean():.1f} "
                  f"ms/problem; optimize_map old {map_ms['old'][r].mean():.1f} new {map_ms['new'][r].mean():.1f}",
                  file=sys.stderr)
    orb_ms = float(np.median(orb))
    solver = f" (solver={args.solver})" if args.solver else ""
    print(f"{args.rounds} rounds (alternating order), old = {args.old}, new = working tree{solver}; {len(problems)} local BAs "
          f"of one sync run of {Path(args.dataset).name}, {len(map_files)} of them with the whole map; "
          f"cv2 ORB yardstick {orb_ms:.2f} ms (median of rounds)\n")
    print("| what (ms per local BA, median over rounds) | problems | old mean | old median | new mean | new median "
          "| new/old (mean) | new mean / ORB yardstick |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for label, ms in (("bundle_adjust (optimize/bundle.py)", ba_ms), ("optimize_map (gather + BA + write back)", map_ms)):
        per = {n: np.median(ms[n], axis=0) for n in ms}
        print(f"| {label} | {per['old'].size} | {per['old'].mean():.1f} | {np.median(per['old']):.1f} | "
              f"{per['new'].mean():.1f} | {np.median(per['new']):.1f} | {per['new'].mean() / per['old'].mean():.2f} | "
              f"{per['new'].mean() / orb_ms:.1f} |")
    print(f"| cv2 ORB yardstick | | {orb_ms:.2f} | | {orb_ms:.2f} | | | |\n")
    diffs = [ba_diff(ba_res["old", i], ba_res["new", i]) for i in range(len(problems))]
    n_obs = sum(x["n_obs"] for x in diffs)
    print("bundle_adjust results, new vs old, worst over problems: pose translation "
          f"{max(x['pose_t'] for x in diffs):.2e} m, rotation {max(x['pose_r'] for x in diffs):.2e} deg, point "
          f"{max(x['point'] for x in diffs):.2e} m; outlier flags that differ {sum(x['outliers_differ'] for x in diffs)} "
          f"of {n_obs} observations ({sum(x['n_outliers'] for x in diffs)} outliers in old)")
    md = [map_res[i] for i in range(len(map_files))]
    print("optimize_map results, new vs old map, worst over problems: keyframe centre "
          f"{max(x['pose_t'] for x in md):.2e} m, rotation {max(x['pose_r'] for x in md):.2e} deg, point "
          f"{max(x['point'] for x in md):.2e} m, normal {max(x['normal'] for x in md):.2e}, max_dist (relative) "
          f"{max(x['max_dist_rel'] for x in md):.2e}; points present in one map only {sum(x['points_differ'] for x in md)}, "
          f"observations in one map only {sum(x['obs_differ'] for x in md)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
