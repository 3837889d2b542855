"""Map points as PLY: the one writer of map.ply and of the REST API's /map?format=ply."""

import numpy as np
import pytest

from hetslam.io.ply import ply_text, write_ply


def _parse(text: str):
    lines = text.splitlines()
    end = lines.index("end_header")
    n = int(next(ln for ln in lines if ln.startswith("element vertex")).split()[-1])
    rows = [ln.split() for ln in lines[end + 1:]]
    assert len(rows) == n
    return lines[:end], np.array([[float(v) for v in r[:3]] for r in rows]).reshape(-1, 3), [int(r[3]) for r in rows]


def test_points_and_ids_survive_to_nine_digits(tmp_path):
    rng = np.random.default_rng(0)
    xyz = rng.normal(0, 50, (40, 3))
    ids = np.arange(40, dtype=np.int64) * 7 + (1 << 40)  # producer-partitioned ids are large
    path = write_ply(tmp_path / "map.ply", ids, xyz)
    head, got, got_ids = _parse(path.read_text())
    assert head[:2] == ["ply", "format ascii 1.0"] and "property int64 id" in head
    assert np.allclose(got, xyz, rtol=1e-8, atol=0) and got_ids == ids.tolist()
    assert path.read_text() == ply_text(ids, xyz)


def test_empty_map_and_bad_lengths():
    head, got, got_ids = _parse(ply_text(np.zeros(0), np.zeros((0, 3))))
    assert "element vertex 0" in head and len(got) == 0 and got_ids == []
    with pytest.raises(ValueError, match="3 ids for 2 points"):
        ply_text(np.arange(3), np.zeros((2, 3)))
