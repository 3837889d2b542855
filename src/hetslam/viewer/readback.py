"""Read a .rrd recording back with rerun's own reader (rerun.chunk.RrdReader, rerun-sdk 0.46+): what
the tests and `hetslam view --summary` use to check what a recording holds."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np

from hetslam.viewer.extra import import_rerun


def read_columns(path: str | Path) -> dict[str, list[dict]]:
    """entity path -> its rows in recording order, each {column: value} (component columns named
    "Archetype:field", timelines by name; values as Python/pyarrow scalars turned into lists)."""
    import_rerun("reading a rerun recording")
    from rerun.chunk import RrdReader

    rows: dict[str, list[dict]] = defaultdict(list)
    for chunk in RrdReader(str(path)).stream():
        batch = chunk.to_record_batch()
        cols = {name: batch.column(name).to_pylist() for name in batch.schema.names if name != "rerun.controls.RowId"}
        for i in range(batch.num_rows):
            rows[str(chunk.entity_path)].append({k: v[i] for k, v in cols.items()})
    for entity in rows:  # chunks may arrive out of time order: sort by frame where there is one
        rows[entity].sort(key=lambda r: (r.get("frame") is not None, r.get("frame") or 0))
    return dict(rows)


def last_array(rows: list[dict], column: str) -> np.ndarray | None:
    """The newest non-empty value of a component column as an array (None when never logged)."""
    for r in reversed(rows):
        v = r.get(column)
        if v is not None:
            return np.asarray(v, dtype=object if column.endswith(":blob") else float)
    return None


def summary(path: str | Path) -> dict[str, int]:
    """entity path -> rows logged (a quick look at what a recording holds)."""
    return {entity: len(r) for entity, r in sorted(read_columns(path).items())}
