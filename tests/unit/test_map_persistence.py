"""Map files: an exact round trip (covisibility rebuilt from the observations), atomic saves, and a
clear error for every kind of bad file."""

from __future__ import annotations

import os
import struct
import zlib

import numpy as np
import pytest

from hetslam.camera import PinholeCamera
from hetslam.map import KeyFrame, Map, MapPoint, ScalePyramid
from hetslam.map.persistence import (
    FORMAT_VERSION,
    MapFileError,
    load_map,
    map_to_bytes,
    save_map,
    vocabulary_fingerprint,
)
from hetslam.vocab import load_default_vocabulary, train_vocabulary

CAM = PinholeCamera(500.0, 500.0, 319.5, 239.5, 640, 480)
PYR = ScalePyramid(1.2, 8)


def _map(seed: int = 0, n_kf: int = 7, n_pts: int = 120, n_kp: int = 90) -> Map:
    rng = np.random.default_rng(seed)
    m = Map(PYR, run="saved-run")
    for k in range(n_kf):
        T = np.eye(4)
        T[:3, 3] = rng.normal(size=3)
        uv = rng.uniform(0, 600, (n_kp, 2))
        m.add_keyframe(KeyFrame(k, 3 * k, 0.1 * k, T, uv, uv + 0.5, rng.integers(0, 8, n_kp), rng.uniform(0, 360, n_kp),
                                rng.integers(0, 256, (n_kp, 32), dtype=np.uint8), np.full(n_kp, -1, np.int64)))
    for pid in range(1000, 1000 + n_pts):
        m.add_point(MapPoint(pid, rng.normal(size=3) + [0, 0, 5], rng.integers(0, 256, 32, dtype=np.uint8), 0, 0,
                             rng.normal(size=3), 0.5, 9.0, visible=5, found=3))
        for k in rng.choice(n_kf, size=rng.integers(2, 5), replace=False):
            free = np.flatnonzero(m.keyframes[int(k)].point_ids < 0)
            m.add_observation(pid, int(k), int(free[0]))
    for k in range(1, n_kf):
        m.parent[k] = k - 1
    m.parent[0] = -1
    m.erase_keyframe(n_kf - 1)  # leaves a culled keyframe's relative pose behind
    return m


def _same(a: Map, b: Map) -> None:
    assert sorted(a.keyframes) == sorted(b.keyframes) and sorted(a.points) == sorted(b.points)
    for k, kf in a.keyframes.items():
        other = b.keyframes[k]
        for name in ("T_cw", "uv", "uvu", "octave", "angle", "desc", "point_ids"):
            np.testing.assert_array_equal(getattr(kf, name), getattr(other, name), err_msg=f"kf {k} {name}")
        assert (kf.frame_index, kf.timestamp) == (other.frame_index, other.timestamp)
        assert a.covisibility(k) == b.covisibility(k)
    for p, mp in a.points.items():
        q = b.points[p]
        np.testing.assert_array_equal(mp.pos, q.pos)
        np.testing.assert_array_equal(mp.desc, q.desc)
        np.testing.assert_array_equal(mp.normal, q.normal)
        assert (mp.min_dist, mp.max_dist, mp.first_kf, mp.ref_kf, mp.visible, mp.found, mp.observations) == \
            (q.min_dist, q.max_dist, q.first_kf, q.ref_kf, q.visible, q.found, q.observations)
    assert a.parent == b.parent
    assert a.culled_rel.keys() == b.culled_rel.keys()
    for k, (par, T) in a.culled_rel.items():
        assert b.culled_rel[k][0] == par
        np.testing.assert_array_equal(b.culled_rel[k][1], T)


@pytest.fixture(scope="module")
def vocab():
    return load_default_vocabulary()


def test_round_trip_is_exact_and_keeps_loop_edges(tmp_path, vocab):
    m = _map()
    path = save_map(m, tmp_path / "m.hsmap", CAM, vocab, "orb_vocab.hsv", loop_edges=[(0, 4), (99, 1)])
    loaded = load_map(path, camera=CAM, pyramid=PYR, vocabulary=vocab)
    _same(m, loaded.map)
    assert loaded.loop_edges == [(0, 4)]  # an edge to a keyframe not in the map is not saved
    assert loaded.map.run == "saved-run"
    assert loaded.meta["vocabulary"]["sha256"] == vocabulary_fingerprint(vocab)
    assert loaded.meta["vocabulary"]["name"] == "orb_vocab.hsv"
    assert not loaded.map.dirty_kfs and not loaded.map.dirty_points  # nothing to send as an update yet
    # the loaded map is a working Map: covisibility queries and edits behave as on the original
    assert loaded.map.best_covisibles(2) == m.best_covisibles(2)


def test_save_replaces_atomically_and_leaves_no_temporary(tmp_path, monkeypatch):
    good = save_map(_map(0), tmp_path / "m.hsmap", CAM)
    before = good.read_bytes()

    def fail(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", fail)
    with pytest.raises(MapFileError, match="cannot write the map"):
        save_map(_map(1), good, CAM)
    assert good.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["m.hsmap"]


def _rewrite(data: bytes, version=None, crc=True) -> bytes:
    magic, ver, n_json, n_payload, c, r = struct.unpack_from("<8sIIQII", data)
    body = data[32:]
    return struct.pack("<8sIIQII", magic, ver if version is None else version, n_json, n_payload,
                       zlib.crc32(body) if crc else c, r) + body


def test_bad_files_raise_errors_naming_file_and_problem(tmp_path):
    data = map_to_bytes(_map(), CAM)
    cases = {
        "missing.hsmap": (None, "does not exist"),
        "truncated.hsmap": (data[: len(data) // 2], "truncated map file"),
        "tiny.hsmap": (data[:10], "shorter than its 32-byte header"),
        "corrupt.hsmap": (data[:-100] + bytes([data[-100] ^ 0xFF]) + data[-99:], "CRC-32 mismatch"),
        "version.hsmap": (_rewrite(data, version=FORMAT_VERSION + 1), f"version {FORMAT_VERSION + 1}, this hetslam reads"),
        "foreign.hsmap": (b"PK\x03\x04" + data[4:], "not a hetslam map file"),
        "trailing.hsmap": (data + b"xx", "unexpected bytes"),
    }
    for name, (content, message) in cases.items():
        path = tmp_path / name
        if content is not None:
            path.write_bytes(content)
        with pytest.raises(MapFileError) as exc:
            load_map(path)
        assert str(path) in str(exc.value) and message in str(exc.value), (name, str(exc.value))


def test_payload_inconsistent_with_description_is_refused(tmp_path):
    # a file whose JSON counts disagree with its arrays (CRC recomputed, so only the check catches it)
    m = _map()
    n = len(m.points)
    data = map_to_bytes(m, CAM)
    n_json = struct.unpack_from("<8sIIQII", data)[2]
    js = data[32:32 + n_json].replace(f'"points": {n}'.encode(), f'"points": {n + 1}'.encode())
    assert len(js) == n_json and js != data[32:32 + n_json]
    path = tmp_path / "counts.hsmap"
    path.write_bytes(_rewrite(data[:32] + js + data[32 + n_json:]))
    with pytest.raises(MapFileError, match=rf"array 'pt_id' is int64 \({n},\), expected int64 \({n + 1},\)"):
        load_map(path)


def test_map_must_fit_the_run_camera_pyramid_and_vocabulary(tmp_path, vocab):
    path = save_map(_map(), tmp_path / "m.hsmap", CAM, vocab, "orb_vocab.hsv")
    other_cam = PinholeCamera(510.0, 500.0, 319.5, 239.5, 640, 480)
    with pytest.raises(MapFileError, match="camera fx = 500.0, this run's camera has fx = 510.0"):
        load_map(path, camera=other_cam)
    with pytest.raises(MapFileError, match="scale factor 1.2 and 8 levels"):
        load_map(path, pyramid=ScalePyramid(1.2, 4))
    rng = np.random.default_rng(0)
    other_vocab = train_vocabulary([rng.integers(0, 256, (60, 32), dtype=np.uint8) for _ in range(4)], k=3, levels=2)
    with pytest.raises(MapFileError, match="built with vocabulary 'orb_vocab.hsv'"):
        load_map(path, vocabulary=other_vocab)
    assert load_map(path, vocabulary=other_vocab, check_vocabulary=False).map.keyframes
