"""Map points as ASCII PLY: one writer for a run's map.ply (hetslam.system.outputs) and the REST
API's /runs/{run}/map?format=ply, so a download equals the file an in-process run writes."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np


def ply_text(ids: np.ndarray, xyz: np.ndarray) -> str:
    """ASCII PLY of map points (world frame) with each point's id as a vertex property."""
    ids = np.asarray(ids, dtype=np.int64).reshape(-1)
    xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    if len(ids) != len(xyz):
        raise ValueError(f"ply_text: {len(ids)} ids for {len(xyz)} points")
    head = ["ply", "format ascii 1.0", "comment hetslam map points (world frame)", f"element vertex {len(ids)}",
            "property double x", "property double y", "property double z", "property int64 id", "end_header"]  # fmt: skip
    body = [f"{p[0]:.9g} {p[1]:.9g} {p[2]:.9g} {int(i)}" for i, p in zip(ids, xyz)]
    return "\n".join(head + body) + "\n"


def write_ply(path: str | os.PathLike, ids: np.ndarray, xyz: np.ndarray) -> Path:
    path = Path(path)
    path.write_text(ply_text(ids, xyz))
    return path
