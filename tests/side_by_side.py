"""Independent sync runs (run_dataset, mode sync) in child processes at once, one per core.

A sync run is one thread (OPENBLAS_NUM_THREADS=1, tracking and mapping inline) and repeats frame
for frame, so running two at once on the 2-core CI machine gives the same results as running them
one after the other, in about half the wall time. Not for the concurrent modes (offline, services):
their outcomes depend on the machine's load."""

from __future__ import annotations

import multiprocessing as mp
from concurrent.futures import ProcessPoolExecutor

from hetslam.system.run import RunSummary, run_dataset


def sync_runs_at_once(runs: dict[str, dict], workers: int = 2) -> dict[str, RunSummary]:
    """{name: run_dataset keyword arguments} -> {name: RunSummary}; each run in a spawned child
    (not forked: the test process may hold Zenoh or OpenCL threads), in the dict's order."""
    for name, kwargs in runs.items():
        assert kwargs.get("mode") == "sync", f"{name}: only sync runs repeat whatever else runs beside them"
    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
        futures = {name: pool.submit(run_dataset, **kwargs) for name, kwargs in runs.items()}
        return {name: f.result() for name, f in futures.items()}
