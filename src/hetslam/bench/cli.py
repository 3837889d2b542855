"""`hetslam bench accel`: every accel job on every device found, side by side (bench/accel.py)."""

from __future__ import annotations


def cmd_bench(args) -> int:
    from hetslam.bench.accel import run_benchmarks

    return run_benchmarks(repeats=args.repeats, as_json=args.json, matches=args.matches, orb_image=args.orb_image)


def add_commands(subparsers) -> None:
    b = subparsers.add_parser("bench", help="benchmarks that print tables")
    b.add_argument("what", choices=["accel"], help="accel: every accel job on every device found")
    b.add_argument("--repeats", type=int, default=30)
    b.add_argument("--matches", type=int, default=2000)
    b.add_argument("--orb-image", default=None, help="image for the orb_extract rows (default: KITTI 07 frame 0 "
                   "from ../shared when there, else a simulator frame)")
    b.add_argument("--json", action="store_true")
    b.set_defaults(func=cmd_bench)
