"""`hetslam accel ransac|normalize|orb|devices`."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from hetslam.accel.backends import BACKENDS, backend_unavailable_reason, list_devices, run_job
from hetslam.accel.errors import AccelJobError
from hetslam.accel.jobs import NormalizeJob, OrbJob, RansacJob


def _load_table(path: str, cols: int, what: str, dtype=float) -> np.ndarray:
    p = Path(path)
    if not p.is_file():
        raise AccelJobError(f"{what} file {path} does not exist")
    rows = []
    for lineno, line in enumerate(p.read_text().splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.replace(",", " ").split()
        if len(parts) != cols:
            raise AccelJobError(f"{path}:{lineno}: {what} line has {len(parts)} values, expected {cols}")
        try:
            rows.append([dtype(v) for v in parts])
        except ValueError:
            raise AccelJobError(f"{path}:{lineno}: {what} line holds a non-number: {s!r}") from None
    if not rows:
        raise AccelJobError(f"{what} file {path} holds no rows")
    return np.array(rows, dtype=np.float64 if dtype is float else np.int64)


def _print(obj: dict, as_json: bool) -> None:
    if as_json:
        json.dump(obj, sys.stdout)
        sys.stdout.write("\n")
    else:
        for k, v in obj.items():
            if isinstance(v, list) and len(v) > 12:
                v = f"[{len(v)} values]"
            print(f"{k}: {v}")


def cmd_ransac(args) -> int:
    m = _load_table(args.matches, 4, "matches")
    sets = None if args.sets is None else _load_table(args.sets, 8, "sample sets", dtype=int)
    seed = args.seed if sets is None else None
    if sets is None and seed is None:
        seed = 0
    it = sets.shape[0] if sets is not None else args.iterations
    job = RansacJob(m[:, :2], m[:, 2:], iterations=it, sigma=args.sigma, sample_sets=sets, seed=seed)
    res = run_job(job, backend=args.backend, device=args.device)
    _print(res.to_dict(), args.json)
    return 0


def cmd_normalize(args) -> int:
    p1 = _load_table(args.points1, 2, "points")
    p2 = None if args.points2 is None else _load_table(args.points2, 2, "points")
    res = run_job(NormalizeJob(p1, p2), backend=args.backend, device=args.device)
    _print(res.to_dict(), args.json)
    return 0


def cmd_orb(args) -> int:
    import cv2

    p = Path(args.image)
    if not p.is_file():
        raise AccelJobError(f"image file {args.image} does not exist")
    img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise AccelJobError(f"image file {args.image} is not an image OpenCV can read")
    job = OrbJob(img, n_features=args.n_features, scale_factor=args.scale_factor, n_levels=args.n_levels,
                 ini_th_fast=args.ini_th_fast, min_th_fast=args.min_th_fast)  # fmt: skip
    t0 = time.perf_counter()
    res = run_job(job, backend=args.backend, device=args.device)
    host_ms = (time.perf_counter() - t0) * 1e3  # includes a device's set-up on its first job
    if args.out:
        np.savez(args.out, uv=res.uv, octave=res.octave, angle=res.angle, response=res.response, size=res.size,
                 desc=res.desc)  # fmt: skip
    per_level = np.bincount(res.octave, minlength=job.n_levels).astype(int).tolist()
    _print({"image": str(p), "width": int(img.shape[1]), "height": int(img.shape[0]), "keypoints": len(res),
            "per_level": per_level, "backend": res.backend, "host_ms": round(host_ms, 3),
            "kernel_ms": None if res.kernel_ms is None else round(res.kernel_ms, 3), "out": args.out}, args.json)  # fmt: skip
    return 0


def cmd_devices(args) -> int:
    import logging
    import os

    from hetslam.accel import opencl_backend

    if args.reprobe:
        os.environ["HETSLAM_OPENCL_PROBE"] = "fresh"  # read before the first probe of this process
    logging.getLogger("hetslam.accel.opencl_probe").setLevel(logging.ERROR)  # listed below instead
    devs = list_devices()
    bad = opencl_backend.unusable()
    if args.json:
        why = {b: backend_unavailable_reason(b) for b in BACKENDS}
        json.dump({"devices": [d.to_dict() for d in devs], "unavailable": {b: w for b, w in why.items() if w},
                   "unusable": [dict(u, backend="opencl") for u in bad]}, sys.stdout)  # fmt: skip
        sys.stdout.write("\n")
        return 0
    for d in devs:
        mem = f"{d.global_mem_bytes / 2**30:.1f} GiB global, {d.local_mem_bytes // 1024} KiB local"
        print(f"{d.backend:7s} {d.type:4s} {d.name}  [{d.vendor}; {d.compute_units} CU; {mem}; "
              f"wg {d.max_work_group_size}; jobs {','.join(d.jobs)}; variant {d.kernel_variant}]")  # fmt: skip
    for u in bad:
        print(f"{'opencl':7s} {u['type']:4s} {u['name']}  UNUSABLE (driver {u['driver']}): {u['advice']}  [{u['error']}]")
    for b in BACKENDS:
        w = backend_unavailable_reason(b)
        if w:
            print(f"{b:7s} -    (none: {w})")
    return 0


def add_commands(subparsers) -> None:
    acc = subparsers.add_parser("accel", help="run accelerator jobs (normalize, ransac_hf) and list devices")
    asub = acc.add_subparsers(dest="accel_command", metavar="ACCEL_COMMAND", required=True)

    def common(p):
        p.add_argument("--backend", choices=BACKENDS, default="numpy")
        p.add_argument("--device", default=None, help="device name as `hetslam accel devices` prints it")
        p.add_argument("--json", action="store_true", help="print the result as JSON")

    r = asub.add_parser("ransac", help="ransac_hf on a matches file (x1 y1 x2 y2 per line, pixels)")
    r.add_argument("matches")
    g = r.add_mutually_exclusive_group()
    g.add_argument("--sets", help="sample sets file: one iteration per line, 8 zero-based match indices")
    g.add_argument("--seed", type=int, default=None, help="seed of the specified generator (default 0)")
    r.add_argument("--iterations", type=int, default=200)
    r.add_argument("--sigma", type=float, default=1.0)
    common(r)
    r.set_defaults(func=cmd_ransac)

    n = asub.add_parser("normalize", help="normalize one or two frames' keypoints (x y per line)")
    n.add_argument("points1")
    n.add_argument("points2", nargs="?", default=None)
    common(n)
    n.set_defaults(func=cmd_normalize)

    o = asub.add_parser("orb", help="orb_extract on an image (read as 8-bit gray); --out FILE.npz for the arrays")
    o.add_argument("image")
    o.add_argument("--out", default=None, help="write uv, octave, angle, response, size, desc to this .npz")
    o.add_argument("--n-features", type=int, default=2000)
    o.add_argument("--scale-factor", type=float, default=1.2)
    o.add_argument("--n-levels", type=int, default=8)
    o.add_argument("--ini-th-fast", type=int, default=20)
    o.add_argument("--min-th-fast", type=int, default=7)
    common(o)
    o.set_defaults(func=cmd_orb)

    d = asub.add_parser("devices", help="list every backend's devices with capabilities, and the unusable ones with why")
    d.add_argument("--json", action="store_true")
    d.add_argument("--reprobe", action="store_true", help="probe every OpenCL device again (ignore the cached verdicts)")
    d.set_defaults(func=cmd_devices)
