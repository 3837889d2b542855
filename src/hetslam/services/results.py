"""A run's results fetched from the REST API into the files an in-process run writes (`hetslam run
--services --out DIR`): trajectory.tum, keyframes.tum, map.ply and status.json."""

from __future__ import annotations

import json
import time
import urllib.error
import urllib.request
from pathlib import Path

from hetslam.transport.errors import ServiceUnavailableError

# file name -> REST path below /runs/{run}; the names are those of hetslam.system.outputs
FILES = {
    "trajectory": ("trajectory.tum", "trajectory?format=tum"),
    "keyframes": ("keyframes.tum", "trajectory?format=tum&keyframes=true"),
    "map": ("map.ply", "map?format=ply"),
    "status": ("status.json", "status"),
}


def _get(url: str, timeout_s: float) -> bytes:
    import os

    token = os.environ.get("HETSLAM_API_TOKEN", "")  # a secure topology's API wants its bearer token
    request = urllib.request.Request(url, headers={"Authorization": f"Bearer {token}"} if token else {})
    try:
        with urllib.request.urlopen(request, timeout=timeout_s) as r:
            return r.read()
    except (urllib.error.URLError, OSError) as exc:
        raise ServiceUnavailableError(f"GET {url}: {getattr(exc, 'reason', exc)}") from None


def wait_until_recorded(api: str, run: str, last_index: int, timeout_s: float = 30.0) -> dict:
    """The run's status once the store has the pose of frame last_index and the mapper has no keyframe
    pending (the feed ends when the tracker answered, the store and the mapper may still be behind);
    after timeout_s the status as it is then."""
    deadline = time.monotonic() + timeout_s
    while True:
        status = json.loads(_get(f"{api}/runs/{run}/status", 10.0))
        done = status.get("last_frame_index", -1) >= last_index and not status.get("keyframes_pending", 0)
        if done or time.monotonic() > deadline:
            return status
        time.sleep(0.2)


def fetch_outputs(api: str, run: str, out: str | Path, last_index: int, timeout_s: float = 30.0) -> dict[str, Path]:
    """Write the run's results under out (created); -> name -> path."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    wait_until_recorded(api, run, last_index, timeout_s)
    files = {}
    for name, (filename, path) in FILES.items():
        (out / filename).write_bytes(_get(f"{api}/runs/{run}/{path}", 30.0))
        files[name] = out / filename
    return files
