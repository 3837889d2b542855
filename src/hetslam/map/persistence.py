"""Map files (.hsmap): save a map, load it back for localization or to continue mapping.

The layout is documented in docs/map-format.md. In short: a 32-byte little-endian header (magic,
version, JSON length, payload length, CRC-32), a UTF-8 JSON description (camera, scale pyramid,
vocabulary reference, counts), and an uncompressed numpy .npz payload of flat arrays (no pickles).
Observations are stored once, as each keyframe keypoint's map point id; covisibility is derived
from them when the map is rebuilt, exactly as the Map keeps it incrementally.

A save writes a temporary file in the target folder and renames it over the target, so a failed or
interrupted save never leaves half a map under the name of a good one. A load checks everything it
reads and raises MapFileError naming the file and what is wrong with it.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import struct
import tempfile
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable

import numpy as np

from hetslam.errors import HetslamError
from hetslam.map.entities import KeyFrame, MapPoint
from hetslam.map.map import Map
from hetslam.map.pyramid import ScalePyramid

MAGIC = b"HSMAP\0\0\0"
FORMAT_VERSION = 1
_HEADER = struct.Struct("<8sIIQII")  # magic, version, json bytes, payload bytes, crc32(json + payload), reserved
CAMERA_TOLERANCE = 1e-6

# name -> (dtype, trailing shape); the leading dimension is the count named by COUNTS
ARRAYS = {
    "kf_id": ("<i8", ()), "kf_frame_index": ("<i8", ()), "kf_timestamp": ("<f8", ()), "kf_T_cw": ("<f8", (4, 4)),
    "kf_parent": ("<i8", ()), "kf_kp_start": ("<i8", ()),
    "kp_uv": ("<f8", (2,)), "kp_uvu": ("<f8", (2,)), "kp_octave": ("<i8", ()), "kp_angle": ("<f8", ()),
    "kp_desc": ("|u1", (32,)), "kp_point": ("<i8", ()),
    "pt_id": ("<i8", ()), "pt_pos": ("<f8", (3,)), "pt_desc": ("|u1", (32,)), "pt_normal": ("<f8", (3,)),
    "pt_min_dist": ("<f8", ()), "pt_max_dist": ("<f8", ()), "pt_first_kf": ("<i8", ()), "pt_ref_kf": ("<i8", ()),
    "pt_visible": ("<i8", ()), "pt_found": ("<i8", ()),
    "culled_id": ("<i8", ()), "culled_parent": ("<i8", ()), "culled_T_cp": ("<f8", (4, 4)),
    "loop_edges": ("<i8", (2,)),
}
COUNTS = {"kf": "keyframes", "kp": "keypoints", "pt": "points", "culled": "culled_keyframes", "loop": "loop_edges"}


class MapFileError(HetslamError):
    """A map file is missing, truncated, corrupt, of another version, or does not fit this run."""


@dataclass
class LoadedMap:
    map: Map
    loop_edges: list[tuple[int, int]]
    meta: dict = field(default_factory=dict)


def vocabulary_fingerprint(vocab) -> str:
    """SHA-256 of the vocabulary's file bytes: which vocabulary a map's bags of words belong to."""
    from hetslam.vocab.fileformat import vocabulary_bytes

    return hashlib.sha256(vocabulary_bytes(vocab)).hexdigest()


def _camera_dict(camera) -> dict:
    return {"fx": camera.fx, "fy": camera.fy, "cx": camera.cx, "cy": camera.cy, "width": int(camera.width),
            "height": int(camera.height), "dist": [float(d) for d in camera.dist]}


# ---- save ---------------------------------------------------------------------------------------
def map_to_bytes(the_map: Map, camera, vocabulary=None, vocabulary_name: str | None = None,
                 loop_edges: Iterable[tuple[int, int]] = ()) -> bytes:
    kf_ids = sorted(the_map.keyframes)
    kfs = [the_map.keyframes[k] for k in kf_ids]
    starts = np.cumsum([0] + [kf.n for kf in kfs])[:-1]
    pt_ids = sorted(the_map.points)
    pts = [the_map.points[p] for p in pt_ids]
    culled = sorted((k, par, T) for k, (par, T) in the_map.culled_rel.items())
    edges = sorted((int(a), int(b)) for a, b in loop_edges if a in the_map.keyframes and b in the_map.keyframes)

    def cat(get, dtype, shape):
        parts = [np.asarray(get(kf), dtype).reshape((-1,) + shape) for kf in kfs]
        return np.concatenate(parts) if parts else np.zeros((0,) + shape, dtype)

    arrays = {
        "kf_id": np.array(kf_ids, np.int64),
        "kf_frame_index": np.array([kf.frame_index for kf in kfs], np.int64),
        "kf_timestamp": np.array([kf.timestamp for kf in kfs], np.float64),
        "kf_T_cw": np.array([kf.T_cw for kf in kfs], np.float64).reshape(-1, 4, 4),
        "kf_parent": np.array([the_map.parent.get(k, -1) for k in kf_ids], np.int64),
        "kf_kp_start": np.asarray(starts, np.int64),
        "kp_uv": cat(lambda kf: kf.uv, np.float64, (2,)),
        "kp_uvu": cat(lambda kf: kf.uvu, np.float64, (2,)),
        "kp_octave": cat(lambda kf: kf.octave, np.int64, ()),
        "kp_angle": cat(lambda kf: kf.angle, np.float64, ()),
        "kp_desc": cat(lambda kf: kf.desc, np.uint8, (32,)),
        "kp_point": cat(lambda kf: np.where(np.isin(kf.point_ids, pt_ids), kf.point_ids, -1), np.int64, ()),
        "pt_id": np.array(pt_ids, np.int64),
        "pt_pos": np.array([p.pos for p in pts], np.float64).reshape(-1, 3),
        "pt_desc": np.array([p.desc for p in pts], np.uint8).reshape(-1, 32),
        "pt_normal": np.array([p.normal for p in pts], np.float64).reshape(-1, 3),
        "pt_min_dist": np.array([p.min_dist for p in pts], np.float64),
        "pt_max_dist": np.array([p.max_dist for p in pts], np.float64),
        "pt_first_kf": np.array([p.first_kf for p in pts], np.int64),
        "pt_ref_kf": np.array([p.ref_kf for p in pts], np.int64),
        "pt_visible": np.array([p.visible for p in pts], np.int64),
        "pt_found": np.array([p.found for p in pts], np.int64),
        "culled_id": np.array([c[0] for c in culled], np.int64),
        "culled_parent": np.array([c[1] for c in culled], np.int64),
        "culled_T_cp": np.array([c[2] for c in culled], np.float64).reshape(-1, 4, 4),
        "loop_edges": np.array(edges, np.int64).reshape(-1, 2),
    }
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    payload = buf.getvalue()
    vocab_ref = None
    if vocabulary is not None:
        vocab_ref = {"name": vocabulary_name or "", "sha256": vocabulary_fingerprint(vocabulary),
                     "k": int(vocabulary.k), "levels": int(vocabulary.levels), "words": int(vocabulary.n_words)}
    meta = {
        "format": "hetslam-map", "version": FORMAT_VERSION, "run": the_map.run,
        "camera": _camera_dict(camera),
        "pyramid": {"scale_factor": float(the_map.pyramid.scale_factor), "n_levels": int(the_map.pyramid.n_levels)},
        "vocabulary": vocab_ref,
        "counts": {"keyframes": len(kfs), "keypoints": int(len(arrays["kp_uv"])), "points": len(pts),
                   "culled_keyframes": len(culled), "loop_edges": len(edges),
                   "observations": int((arrays["kp_point"] >= 0).sum())},
    }
    js = json.dumps(meta, indent=1, sort_keys=True).encode()
    header = _HEADER.pack(MAGIC, FORMAT_VERSION, len(js), len(payload), zlib.crc32(js + payload), 0)
    return header + js + payload


def save_map(the_map: Map, path, camera, vocabulary=None, vocabulary_name: str | None = None,
             loop_edges: Iterable[tuple[int, int]] = ()) -> Path:
    """Write the map to path: a temporary file in the same folder, then an atomic rename."""
    path = Path(path)
    data = map_to_bytes(the_map, camera, vocabulary, vocabulary_name, loop_edges)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise MapFileError(f"{path}: cannot write the map ({exc.strerror})") from None
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, path.stat().st_mode & 0o777 if path.exists() else 0o644)
        os.replace(tmp, path)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        raise MapFileError(f"{path}: cannot write the map ({exc.strerror})") from None
    return path


# ---- load ---------------------------------------------------------------------------------------
def load_map(path, camera=None, pyramid: ScalePyramid | None = None, vocabulary=None, run: str | None = None,
             check_vocabulary: bool = True) -> LoadedMap:
    """Read a map file. With camera / pyramid / vocabulary given, the map must have been built with
    the same intrinsics, scale pyramid and (check_vocabulary) vocabulary, else MapFileError."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise MapFileError(f"{path}: map file does not exist") from None
    except OSError as exc:
        raise MapFileError(f"{path}: cannot read the map file ({exc.strerror})") from None
    return map_from_bytes(data, str(path), camera, pyramid, vocabulary, run, check_vocabulary)


def map_from_bytes(data: bytes, name: str = "<bytes>", camera=None, pyramid: ScalePyramid | None = None,
                   vocabulary=None, run: str | None = None, check_vocabulary: bool = True) -> LoadedMap:
    meta, arrays = _read_container(data, name)
    _check_fits(meta, name, camera, pyramid, vocabulary, check_vocabulary)
    pyr = ScalePyramid(meta["pyramid"]["scale_factor"], meta["pyramid"]["n_levels"])
    if pyramid is not None:
        pyr = pyramid
    the_map = _build(arrays, name, pyr, run if run is not None else str(meta.get("run", "default")))
    edges = [(int(a), int(b)) for a, b in arrays["loop_edges"]]
    return LoadedMap(the_map, edges, meta)


def _read_container(data: bytes, name: str) -> tuple[dict, dict[str, np.ndarray]]:
    if len(data) < _HEADER.size:
        raise MapFileError(f"{name}: truncated map file: {len(data)} bytes, shorter than its {_HEADER.size}-byte header")
    magic, version, n_json, n_payload, crc, _ = _HEADER.unpack_from(data)
    if magic != MAGIC:
        raise MapFileError(f"{name}: not a hetslam map file (starts with {data[:8]!r}, expected {MAGIC!r})")
    if version != FORMAT_VERSION:
        raise MapFileError(f"{name}: map file format version {version}, this hetslam reads version {FORMAT_VERSION}")
    expected = _HEADER.size + n_json + n_payload
    if len(data) < expected:
        raise MapFileError(f"{name}: truncated map file: {len(data)} bytes, its header announces {expected}")
    if len(data) > expected:
        raise MapFileError(f"{name}: {len(data) - expected} unexpected bytes after the map payload")
    body = data[_HEADER.size:]
    if zlib.crc32(body) != crc:
        raise MapFileError(f"{name}: corrupt map file: CRC-32 mismatch (file {crc:#010x}, content {zlib.crc32(body):#010x})")
    try:
        meta = json.loads(body[:n_json].decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise MapFileError(f"{name}: the map's JSON description is unreadable ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != "hetslam-map" or meta.get("version") != FORMAT_VERSION:
        raise MapFileError(f"{name}: the JSON description is not a hetslam-map version {FORMAT_VERSION} description")
    for key in ("camera", "pyramid", "counts"):
        if not isinstance(meta.get(key), dict):
            raise MapFileError(f"{name}: the JSON description lacks '{key}'")
    try:
        with np.load(io.BytesIO(body[n_json:]), allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except (ValueError, OSError, zipfile.BadZipFile, EOFError) as exc:
        raise MapFileError(f"{name}: the map's array payload is unreadable ({exc})") from None
    counts = meta["counts"]
    for arr_name, (dtype, shape) in ARRAYS.items():
        a = arrays.get(arr_name)
        if a is None:
            raise MapFileError(f"{name}: array '{arr_name}' is missing")
        count_key = COUNTS[arr_name.split("_")[0]]
        n = counts.get(count_key)
        if a.dtype != np.dtype(dtype) or a.shape != (n,) + shape:
            raise MapFileError(f"{name}: array '{arr_name}' is {a.dtype} {a.shape}, expected {np.dtype(dtype)} "
                               f"{(n,) + shape} ({count_key} = {n})")
    return meta, arrays


def _check_fits(meta: dict, name: str, camera, pyramid, vocabulary, check_vocabulary: bool) -> None:
    if camera is not None:
        c = meta["camera"]
        mine = _camera_dict(camera)
        for key in ("fx", "fy", "cx", "cy"):
            if abs(float(c.get(key, np.nan)) - mine[key]) > CAMERA_TOLERANCE * max(1.0, abs(mine[key])):
                raise MapFileError(f"{name}: the map was built with camera {key} = {c.get(key)}, this run's camera has "
                                   f"{key} = {mine[key]}")
        for key in ("width", "height"):
            if mine[key] and c.get(key) and int(c[key]) != mine[key]:
                raise MapFileError(f"{name}: the map was built for {key} {c[key]} px images, this run has {mine[key]} px")
    if pyramid is not None:
        p = meta["pyramid"]
        if abs(float(p.get("scale_factor", np.nan)) - pyramid.scale_factor) > 1e-9 or p.get("n_levels") != pyramid.n_levels:
            raise MapFileError(f"{name}: the map was built with ORB scale factor {p.get('scale_factor')} and "
                               f"{p.get('n_levels')} levels, this run uses {pyramid.scale_factor} and {pyramid.n_levels}")
    if vocabulary is not None and check_vocabulary:
        ref = meta.get("vocabulary")
        if ref:
            mine = vocabulary_fingerprint(vocabulary)
            if ref.get("sha256") != mine:
                raise MapFileError(f"{name}: the map was built with vocabulary '{ref.get('name') or '?'}' "
                                   f"(sha256 {str(ref.get('sha256'))[:12]}...), this run uses another one "
                                   f"(sha256 {mine[:12]}...)")


def _build(a: dict[str, np.ndarray], name: str, pyramid: ScalePyramid, run: str) -> Map:
    kf_ids = a["kf_id"]
    pt_ids = a["pt_id"]
    n_kp = len(a["kp_uv"])
    if len(np.unique(kf_ids)) != len(kf_ids) or len(np.unique(pt_ids)) != len(pt_ids):
        raise MapFileError(f"{name}: duplicate keyframe or map point ids")
    starts = a["kf_kp_start"]
    ends = np.append(starts[1:], n_kp)
    if len(starts) and (starts[0] != 0 or np.any(ends < starts) or ends[-1] != n_kp):
        raise MapFileError(f"{name}: keyframe keypoint ranges (kf_kp_start) do not tile the {n_kp} keypoints")
    known_pts = set(pt_ids.tolist())
    bad_ref = set(a["kp_point"][a["kp_point"] >= 0].tolist()) - known_pts
    if bad_ref:
        raise MapFileError(f"{name}: keypoints refer to {len(bad_ref)} map points that are not in the file "
                           f"(e.g. {sorted(bad_ref)[0]})")
    known_kfs = set(kf_ids.tolist())
    if np.any(a["kp_octave"] < 0) or np.any(a["kp_octave"] >= pyramid.n_levels):
        raise MapFileError(f"{name}: keypoint octaves outside 0..{pyramid.n_levels - 1}")
    for arr_name in ("kf_T_cw", "pt_pos", "kp_uvu"):
        if not np.all(np.isfinite(a[arr_name])):
            raise MapFileError(f"{name}: array '{arr_name}' holds non-finite values")
    the_map = Map(pyramid, run)
    for i, pid in enumerate(pt_ids.tolist()):
        the_map.points[pid] = MapPoint(pid, a["pt_pos"][i].copy(), a["pt_desc"][i].copy(), int(a["pt_first_kf"][i]),
                                       int(a["pt_ref_kf"][i]), a["pt_normal"][i].copy(), float(a["pt_min_dist"][i]),
                                       float(a["pt_max_dist"][i]), visible=int(a["pt_visible"][i]),
                                       found=int(a["pt_found"][i]))
    for i, kid in enumerate(kf_ids.tolist()):
        parent = int(a["kf_parent"][i])
        if parent != -1 and parent not in known_kfs:
            raise MapFileError(f"{name}: keyframe {kid} has parent {parent}, which is not in the file")
        s, e = int(starts[i]), int(ends[i])
        kf = KeyFrame(kid, int(a["kf_frame_index"][i]), float(a["kf_timestamp"][i]), a["kf_T_cw"][i].copy(),
                      a["kp_uv"][s:e].copy(), a["kp_uvu"][s:e].copy(), a["kp_octave"][s:e].copy(),
                      a["kp_angle"][s:e].copy(), a["kp_desc"][s:e].copy(), a["kp_point"][s:e].copy())
        the_map.parent[kid] = parent
        the_map.add_keyframe(kf)  # links the observations; covisibility follows from them
    for i, kid in enumerate(a["culled_id"].tolist()):
        the_map.culled_rel[kid] = (int(a["culled_parent"][i]), a["culled_T_cp"][i].copy())
    for p in list(the_map.points.values()):
        if p.ref_kf not in the_map.keyframes and p.observations:
            p.ref_kf = next(iter(p.observations))
    for k in a["loop_edges"].ravel().tolist():
        if k not in known_kfs:
            raise MapFileError(f"{name}: a loop edge refers to keyframe {k}, which is not in the file")
    the_map._reset_changes()
    return the_map
