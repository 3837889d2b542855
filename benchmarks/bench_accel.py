"""Accel benchmark table (same as `hetslam bench accel`): python benchmarks/bench_accel.py [--json] [--repeats N]."""

import argparse
import sys

from hetslam.bench.accel import run_benchmarks

if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--repeats", type=int, default=30)
    p.add_argument("--matches", type=int, default=2000)
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    sys.exit(run_benchmarks(repeats=a.repeats, as_json=a.json, matches=a.matches))
