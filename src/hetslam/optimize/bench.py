"""Timing of optimize_pose and bundle_adjust on synthetic data: python -m hetslam.optimize.bench"""

from __future__ import annotations

import argparse
import time

import numpy as np

from hetslam.geometry.poses import invert_pose, make_pose, so3_exp
from hetslam.geometry.synthetic import IMAGE_SIZE, K_TUM1
from hetslam.optimize.bundle import bundle_adjust
from hetslam.optimize.pose import optimize_pose


def _frame(m, rng):
    T_cw = make_pose(so3_exp([0.1, -0.2, 0.05]), [0.3, 0.1, -0.5])
    T_wc = invert_pose(T_cw)
    uv0 = rng.uniform([0, 0], IMAGE_SIZE, size=(m, 2))
    rays = np.column_stack([(uv0 - K_TUM1[:2, 2]) / np.diag(K_TUM1)[:2], np.ones(m)])
    Xw = (rays * rng.uniform(2, 10, size=(m, 1))) @ T_wc[:3, :3].T + T_wc[:3, 3]
    uv = uv0 + rng.normal(0, 1, size=(m, 2))
    out = rng.random(m) < 0.2
    uv[out] += rng.uniform(10, 50, size=(int(out.sum()), 2))
    T0 = T_cw @ make_pose(so3_exp([0.01, -0.01, 0.005]), [0.03, -0.02, 0.02])
    return T0, Xw, uv, np.ones(m)


def _ba_problem(n_kf, n_pts, rng):
    poses = {k: invert_pose(make_pose(so3_exp([0.0, 0.02 * k, 0.0]), [0.2 * k, 0.0, 0.0])) for k in range(n_kf)}
    pts = {i: rng.uniform([-3.0, -2.0, 4.0], [3.0 + 0.2 * n_kf, 2.0, 10.0]) for i in range(n_pts)}
    kf, pt, uv = [], [], []
    for k, T in poses.items():
        X = np.array(list(pts.values()))
        Xc = X @ T[:3, :3].T + T[:3, 3]
        u = K_TUM1[0, 0] * Xc[:, 0] / Xc[:, 2] + K_TUM1[0, 2]
        v = K_TUM1[1, 1] * Xc[:, 1] / Xc[:, 2] + K_TUM1[1, 2]
        ok = (Xc[:, 2] > 0) & (u >= 0) & (u < IMAGE_SIZE[0]) & (v >= 0) & (v < IMAGE_SIZE[1])
        for i in np.flatnonzero(ok):
            kf.append(k)
            pt.append(i)
            uv.append([u[i], v[i]])
    uv = np.array(uv) + rng.normal(0, 0.7, size=(len(uv), 2))
    pts0 = {i: x + rng.normal(0, 0.05, 3) for i, x in pts.items()}
    return poses, pts0, (np.array(kf), np.array(pt), uv, np.ones(len(uv)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=11)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    print("| what | size | median ms |")
    print("| --- | --- | --- |")
    for m in (300, 1000, 1500):
        T0, Xw, uv, w = _frame(m, rng)
        ts = []
        for _ in range(args.repeats):
            t = time.perf_counter()
            optimize_pose(T0, Xw, uv, w, K_TUM1)
            ts.append(time.perf_counter() - t)
        print(f"| optimize_pose (4 rounds x 10 it) | {m} points | {np.median(ts) * 1e3:.1f} |")
    for n_kf, n_pts in ((10, 1000), (20, 3000)):
        poses, pts, obs = _ba_problem(n_kf, n_pts, rng)
        ts = []
        for _ in range(max(1, args.repeats // 4)):
            t = time.perf_counter()
            bundle_adjust(poses, {0, 1}, pts, obs, K_TUM1)
            ts.append(time.perf_counter() - t)
        print(f"| bundle_adjust (5 + 10 it) | {n_kf} kf, {n_pts} pts, {len(obs[0])} obs | {np.median(ts) * 1e3:.0f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
