"""Old tree vs this one: every decision and number of the map initializer, on synthetic scenes, the
bench scene (numpy and opencl) and the tracker's initialization on KITTI 07.

    git archive <old-commit> src | tar -x -C /tmp/old
    OCL_ICD_VENDORS=/etc/OpenCL/vendors/pocl.icd PYTHONPATH=$PWD/src python benchmarks/compare_initialization.py --old-src /tmp/old/src

Each tree runs in a subprocess (PYTHONPATH = that tree) that pickles its results; this process compares
them: ok, reason, model, counts and good flags exactly; R, t, points and parallax as relative
differences (points split into those with measurable parallax, the map's, and the far ones ORB-SLAM2
counts but never maps). Prints MISMATCHES: none when every decision is the same and every
point/R/t within 1e-9 relative.
"""

import os
import subprocess
import sys
import tempfile
from pathlib import Path

HERE_SRC = Path(__file__).resolve().parents[1] / "src"

DUMP = r'''
import pickle, sys, numpy as np
import hetslam
from hetslam.accel import RansacJob, run_job
from hetslam.accel.scenes import K_TUM1, two_view_scene as accel_scene
from hetslam.geometry import reconstruct_f, reconstruct_h, skew, check_rt
from hetslam.geometry.poses import so3_exp
from hetslam.initializer import initialize

PLANE_N = np.array([np.sin(np.radians(20)), 0.0, np.cos(np.radians(20))])
K_TUM1_EXACT = np.array([[517.306408, 0.0, 318.643040], [0.0, 516.469215, 255.313989], [0.0, 0.0, 1.0]])  # TUM1.yaml


def two_view_scene(n, planar, noise_px, outlier_ratio, seed, rotation_deg=(2.0, -4.0, 1.0), translation=(0.6, 0.05, 0.1)):
    """The scenes of the comparison, carried here so that every tree gets the same input (it was
    hetslam.geometry.synthetic, which newer trees no longer have): points 3-8 m ahead, or on the
    plane PLANE_N . X = 4, seen from identity and (R21, t21)."""
    from types import SimpleNamespace
    K = K_TUM1_EXACT
    rng = np.random.default_rng(seed)
    R21 = so3_exp(np.radians(np.asarray(rotation_deg, dtype=float)))
    t21 = np.asarray(translation, dtype=float)
    w, h = 640, 480
    proj = lambda X: np.stack([K[0, 0] * X[:, 0] / X[:, 2] + K[0, 2], K[1, 1] * X[:, 1] / X[:, 2] + K[1, 2]], axis=1)
    pts = []
    while sum(len(p) for p in pts) < n:
        m = 4 * n
        uv = rng.uniform([0, 0], [w, h], size=(m, 2))
        rays = np.column_stack([(uv[:, 0] - K[0, 2]) / K[0, 0], (uv[:, 1] - K[1, 2]) / K[1, 1], np.ones(m)])
        depth = 4.0 / (rays @ PLANE_N) if planar else rng.uniform(3.0, 8.0, size=m)
        X = rays * depth[:, None]
        X2 = X @ R21.T + t21
        u2 = proj(X2)
        keep = (X2[:, 2] > 0.5) & (u2[:, 0] >= 0) & (u2[:, 0] < w) & (u2[:, 1] >= 0) & (u2[:, 1] < h)
        pts.append(X[keep])
    X = np.concatenate(pts)[:n]
    x1 = proj(X) + rng.normal(0.0, noise_px, size=(n, 2))
    x2 = proj(X @ R21.T + t21) + rng.normal(0.0, noise_px, size=(n, 2))
    outlier = rng.random(n) < outlier_ratio
    x2[outlier] = rng.uniform([0, 0], [w, h], size=(int(outlier.sum()), 2))
    return SimpleNamespace(K=K.copy(), R21=R21, t21=t21, points=X, x1=x1, x2=x2, outlier=outlier)


out = {"file": hetslam.__file__}

def rec_dict(r):
    return {k: getattr(r, k) for k in ("ok", "reason", "R21", "t21", "points", "triangulated", "parallax_deg", "n_good", "hypotheses")}

def init_dict(r):
    d = {k: getattr(r, k) for k in ("ok", "reason", "model", "R21", "t21", "points", "triangulated", "parallax_deg", "n_triangulated")}
    return d

# 1. synthetic scenes: true and RANSAC models, F and H, many seeds and settings
recs = []
for seed in range(60):
    planar = seed % 2 == 0
    kw = {}
    if seed % 5 == 0:
        kw = dict(translation=(0.04, 0.0, 0.0), rotation_deg=(0.0, 0.5, 0.0))  # low parallax
    s = two_view_scene(n=300 + 10 * seed, planar=planar, noise_px=0.3 + 0.02 * seed, outlier_ratio=0.2, seed=100 + seed, **kw)
    Kinv = np.linalg.inv(s.K)
    F = Kinv.T @ skew(s.t21) @ s.R21 @ Kinv
    H = s.K @ (s.R21 + np.outer(s.t21, PLANE_N) / 4.0) @ Kinv
    inl = ~s.outlier
    recs.append(("F_true", seed, rec_dict(reconstruct_f(F, inl, s.x1, s.x2, s.K))))
    recs.append(("H_true", seed, rec_dict(reconstruct_h(H, inl, s.x1, s.x2, s.K))))
    recs.append(("F_all", seed, rec_dict(reconstruct_f(F, np.ones(len(inl), bool), s.x1, s.x2, s.K))))
    r = initialize(s.x1, s.x2, s.K, seed=seed)
    recs.append(("init_numpy", seed, init_dict(r)))
    recs.append(("checkrt", seed, check_rt(s.R21, s.t21 / np.linalg.norm(s.t21), s.x1, s.x2, inl, s.K)))
out["synthetic"] = recs
# 2. the bench scene on both backends
x1, x2, _ = accel_scene(2000, planar=0.0, outliers=0.2, noise_px=1.0, seed=0)
b = {}
for be in ("numpy", "opencl"):
    b[be] = init_dict(initialize(x1, x2, K_TUM1, backend=be))
    rr = run_job(RansacJob(x1, x2, iterations=200, sigma=1.0, seed=0), backend=be)
    b[be + "_recH"] = rec_dict(reconstruct_h(rr.H21, rr.inliers_h, x1, x2, K_TUM1))
    b[be + "_recF"] = rec_dict(reconstruct_f(rr.F21, rr.inliers_f, x1, x2, K_TUM1))
x1p, x2p, _ = accel_scene(2000, planar=1.0, outliers=0.2, noise_px=1.0, seed=0)
b["planar_opencl"] = init_dict(initialize(x1p, x2p, K_TUM1, backend="opencl"))
out["bench"] = b
# 3. the tracker's initialization on KITTI 07
if len(sys.argv) > 2 and sys.argv[2] == "kitti":
    import hetslam.tracking.tracker as trk
    from hetslam.io.datasets import open_dataset
    from hetslam.io.settings import find_settings, load_settings
    from hetslam.system.slam import tracker_config
    calls = []
    real = trk.initialize
    def rec_init(x1, x2, K, **kw):
        r = real(x1, x2, K, **kw)
        calls.append({"x1": x1.copy(), "x2": x2.copy(), "K": K.copy(), "kw": kw, "res": init_dict(r)})
        return r
    trk.initialize = rec_init
    ds = open_dataset("/work/shared/datasets/kitti07-000-159")
    settings = load_settings(find_settings("KITTI04-12")).with_image_size(*ds.image_size)
    t = trk.Tracker(settings.camera, tracker_config(settings), lambda m: None)
    states = []
    for i, fr in enumerate(ds):
        res = t.track(fr.index, fr.timestamp, fr.image)
        states.append((fr.index, t.state.name, t.reason))
        if t.state.name == "OK":
            break
    m = t.map
    out["kitti"] = {"calls": calls, "states": states, "last_init": t.last_init,
                    "kfs": {k: (kf.frame_index if hasattr(kf, "frame_index") else None, kf.T_cw.copy()) for k, kf in m.keyframes.items()},
                    "points": {p: mp.position.copy() if hasattr(mp, "position") else mp.pos.copy() for p, mp in m.points.items()}}
with open(sys.argv[1], "wb") as f:
    pickle.dump(out, f)
print("dumped", out["file"])
'''


def compare(old_pkl, new_pkl):
    import pickle
    import numpy as np
    a = pickle.load(open(old_pkl, "rb")); b = pickle.load(open(new_pkl, "rb"))
    print("old:", a["file"], "\nnew:", b["file"])
    worst = {"points_good": 0.0, "points_far": 0.0, "R": 0.0, "t": 0.0, "par_chosen": 0.0, "par_hyps": 0.0}
    bad = []
    def relmax(x, y):
        x = np.asarray(x, float); y = np.asarray(y, float)
        if x.shape != y.shape: return np.inf
        fx, fy = np.isfinite(x), np.isfinite(y)
        if not np.array_equal(fx, fy): return np.inf
        if not fx.any(): return 0.0
        d = np.abs(x[fx] - y[fx]); s = np.maximum(np.abs(y[fx]), 1e-300)
        if x.ndim == 2 and x.shape[1] == 3 and fx.all(axis=1).sum():  # per point, relative to its norm
            m = fx.all(axis=1)
            return float(np.max(np.linalg.norm(x[m] - y[m], axis=1) / np.linalg.norm(y[m], axis=1)))
        return float(np.max(d / np.maximum(np.abs(y[fx]).max(), 1e-300)))
    def cmp(tag, da, db):
        for k in da:
            va, vb = da[k], db[k]
            if k in ("ok", "reason", "model", "n_good", "n_triangulated"):
                if va != vb: bad.append((tag, k, va, vb))
            elif k == "triangulated":
                if not np.array_equal(va, vb): bad.append((tag, k, int(np.sum(va != vb))))
            elif k == "hypotheses":
                if [h[0] for h in va] != [h[0] for h in vb]: bad.append((tag, k, va, vb))
                worst["par_hyps"] = max(worst["par_hyps"], max((abs(p - q) / max(abs(q), 1e-300) for (_, p), (_, q) in zip(va, vb)), default=0))
            elif k == "parallax_deg":
                worst["par_chosen"] = max(worst["par_chosen"], abs(va - vb) / max(abs(vb), 1e-300))
            elif va is None or vb is None:
                if not (va is None and vb is None): bad.append((tag, k, "None mismatch"))
            else:
                if k == "points":
                    g = np.asarray(db["triangulated"])
                    r = relmax(vb[g], va[g]); worst["points_good"] = max(worst["points_good"], r)
                    rf = relmax(vb[~g], va[~g]); worst["points_far"] = max(worst["points_far"], rf)
                    r = max(r, rf)
                else:
                    r = relmax(vb, va)
                    key = {"R21": "R", "t21": "t"}[k]
                    worst[key] = max(worst[key], r)
                if r > 1e-9: bad.append((tag, k, r))
    n = 0
    for (ta, sa, da), (tb, sb, db) in zip(a["synthetic"], b["synthetic"]):
        assert (ta, sa) == (tb, sb)
        if ta == "checkrt":
            if da[0] != db[0] or not np.array_equal(da[2], db[2]): bad.append((ta, sa, "n/good"))
            worst["points_good"] = max(worst["points_good"], relmax(db[1][db[2]], da[1][da[2]])); worst["points_far"] = max(worst["points_far"], relmax(db[1][~db[2]], da[1][~da[2]]))
            worst["par_chosen"] = max(worst["par_chosen"], abs(da[3] - db[3]) / max(da[3], 1e-300))
        else:
            cmp(f"{ta}/{sa}", da, db)
        n += 1
    print(f"synthetic: {n} cases compared")
    ok_counts = {}
    for (ta, sa, da) in b["synthetic"]:
        if ta != "checkrt": ok_counts.setdefault(ta, [0, 0])[0 if da["ok"] else 1] += 1
    print("  ok/failed per kind (new):", ok_counts)
    for k in a["bench"]:
        cmp("bench/" + k, a["bench"][k], b["bench"][k])
    print("bench scene:", {k: (v["ok"], v.get("model"), v.get("n_triangulated", v.get("n_good"))) for k, v in b["bench"].items()})
    if "kitti" in a:
        ka, kb = a["kitti"], b["kitti"]
        print("KITTI states equal:", ka["states"] == kb["states"], "; init pair old", ka["last_init"], "new", kb["last_init"],
              "; frames until OK", len(kb["states"]), "; initialize calls", len(ka["calls"]), len(kb["calls"]))
        print("  final state:", kb["states"][-1])
        for i, (ca, cb) in enumerate(zip(ka["calls"], kb["calls"])):
            same_in = np.array_equal(ca["x1"], cb["x1"]) and np.array_equal(ca["x2"], cb["x2"])
            if not same_in: bad.append(("kitti call inputs differ", i))
            cmp(f"kitti/call{i}", ca["res"], cb["res"])
            print(f"  call {i}: inputs same {same_in}, ok {cb['res']['ok']}, model {cb['res']['model']}, "
                  f"n_tri {ca['res']['n_triangulated']} -> {cb['res']['n_triangulated']}, reason {cb['res']['reason'][:70]!r}")
        if set(ka["kfs"]) != set(kb["kfs"]) or set(ka["points"]) != set(kb["points"]):
            bad.append(("kitti map ids differ",))
        else:
            dT = max(np.abs(ka["kfs"][k][1] - kb["kfs"][k][1]).max() for k in ka["kfs"])
            P = np.array([ka["points"][p] for p in ka["points"]]); Q = np.array([kb["points"][p] for p in ka["points"]])
            dP = float(np.max(np.linalg.norm(P - Q, axis=1) / np.linalg.norm(P, axis=1)))
            print(f"  initial map: {len(kb['kfs'])} keyframes, {len(P)} points; max |dT_cw| {dT:.2e}, max point rel diff {dP:.2e}")
            if dP > 1e-9 or dT > 1e-9: bad.append(("kitti map differs", dT, dP))
    print("worst relative differences (new vs old; points_good: parallax measurable = map points, points_far: counted with cos >= 0.99998; par_chosen: the chosen/one hypothesis, par_hyps: every hypothesis):\n ", {k: f"{v:.2e}" for k, v in worst.items()})
    print("MISMATCHES:", bad if bad else "none")
    return 1 if bad else 0


def main() -> int:
    import argparse

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--old-src", required=True, type=Path)
    a = p.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="cmp_init_"))
    out = {}
    for name, src in (("old", a.old_src.resolve()), ("new", HERE_SRC)):
        env = dict(os.environ, PYTHONPATH=str(src))
        env.setdefault("HETSLAM_SETTINGS_DIR", str(HERE_SRC.parent / "settings"))
        out[name] = tmp / f"{name}.pkl"
        subprocess.run([sys.executable, "-c", DUMP, str(out[name]), "kitti"], env=env, check=True)
    return compare(out["old"], out["new"])


if __name__ == "__main__":
    sys.exit(main())
