"""Hamming distances between 256-bit descriptors (ORB-SLAM2 ORBmatcher::DescriptorDistance)."""

from __future__ import annotations

import numpy as np

from hetslam.features.errors import FeatureError
from hetslam.features.keypoints import DESCRIPTOR_BYTES

_POPCOUNT8 = np.array([bin(i).count("1") for i in range(256)], dtype=np.uint8)


def _as_desc(d: np.ndarray, name: str) -> np.ndarray:
    d = np.asarray(d)
    if d.ndim != 2 or d.shape[1] != DESCRIPTOR_BYTES or d.dtype != np.uint8:
        raise FeatureError(f"{name} must be (N,{DESCRIPTOR_BYTES}) uint8 descriptors, got {d.shape} {d.dtype}")
    return np.ascontiguousarray(d)


def _popcount_rows(x: np.ndarray) -> np.ndarray:
    """Bits set per row of a (K,32) uint8 array."""
    if hasattr(np, "bitwise_count"):  # numpy >= 2: hardware popcount on 64-bit words
        return np.bitwise_count(x.view(np.uint64)).sum(axis=1, dtype=np.int32)
    return _POPCOUNT8[x].sum(axis=1, dtype=np.int32)  # byte lookup table


def hamming_pairs(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(K,) int32 distances between rows a[k] and b[k]."""
    a = _as_desc(a, "hamming_pairs: a")
    b = _as_desc(b, "hamming_pairs: b")
    if a.shape != b.shape:
        raise FeatureError(f"hamming_pairs: a and b must have the same shape, got {a.shape} and {b.shape}")
    return _popcount_rows(np.bitwise_xor(a, b))


def hamming_rows(a: np.ndarray, ia: np.ndarray, b: np.ndarray, ib: np.ndarray) -> np.ndarray:
    """(K,) distances between a[ia[k]] and b[ib[k]] without building the gathered copies as uint8."""
    a64 = _as_desc(a, "hamming_rows: a").view(np.uint64)
    b64 = _as_desc(b, "hamming_rows: b").view(np.uint64)
    x = np.bitwise_xor(a64[ia], b64[ib])
    if hasattr(np, "bitwise_count"):
        return np.bitwise_count(x).sum(axis=1, dtype=np.int32)
    return _POPCOUNT8[x.view(np.uint8)].sum(axis=1, dtype=np.int32)


def hamming_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(Na,Nb) int32 distances between every row of a and every row of b.

    Computed as |a| + |b| - 2 a.b on the unpacked bits with one float32 matrix product (exact: all
    values are small integers); on this kind of machine that is several times faster than OpenCV's
    batchDistance / BFMatcher for a full matrix. Expensive for large inputs: use a FeatureGrid or
    another restriction where one exists."""
    a = _as_desc(a, "hamming_matrix: a")
    b = _as_desc(b, "hamming_matrix: b")
    if len(a) == 0 or len(b) == 0:
        return np.zeros((len(a), len(b)), np.int32)
    ua = np.unpackbits(a, axis=1).astype(np.float32)
    ub = np.unpackbits(b, axis=1).astype(np.float32)
    dot = ua @ ub.T
    return (ua.sum(1)[:, None] + ub.sum(1)[None, :] - 2.0 * dot).astype(np.int32)


hamming = hamming_matrix  # name used in docs/architecture.md
