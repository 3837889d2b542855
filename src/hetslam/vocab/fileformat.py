"""The vocabulary file (.hsv): a fixed little-endian header followed by raw arrays.

    offset size  field
    0      8     magic b"HSVOCAB\\0"
    8      4     format version (uint32), FORMAT_VERSION
    12     4     k, branching factor (uint32)
    16     4     L, levels (uint32)
    20     4     n_nodes (uint32), root included
    24     4     n_words (uint32)
    28     4     weighting (uint32): 0 = TF-IDF; scoring is L1 (DBoW2's ORB-SLAM2 setting)
    32     8     payload bytes (uint64)
    40     4     CRC-32 of the payload (zlib.crc32)
    44     4     reserved, 0
    48     ...   payload: parent int32[n_nodes], node_desc uint8[n_nodes*32], word_node int32[n_words],
                 idf float32[n_words]

Loading is a read, a CRC and four np.frombuffer views plus the tree checks of Vocabulary; it takes
milliseconds where ORB-SLAM2's text vocabulary took seconds. Files are written to a temporary
name in the same folder and renamed, so a failed save never leaves half a file under the name.
"""

from __future__ import annotations

import os
import struct
import tempfile
import zlib
from importlib import resources
from pathlib import Path

import numpy as np

from hetslam.vocab.errors import VocabularyError, VocabularyFileError
from hetslam.vocab.tree import DESCRIPTOR_BYTES, Vocabulary

MAGIC = b"HSVOCAB\0"
FORMAT_VERSION = 1
WEIGHTING_TF_IDF = 0
_HEADER = struct.Struct("<8sIIIIIIQII")
DEFAULT_VOCABULARY = "orb_vocab.hsv"


def _payload_sizes(n_nodes: int, n_words: int) -> list[int]:
    return [4 * n_nodes, DESCRIPTOR_BYTES * n_nodes, 4 * n_words, 4 * n_words]


def vocabulary_bytes(vocab: Vocabulary) -> bytes:
    payload = b"".join([
        vocab.parent.astype("<i4").tobytes(), np.ascontiguousarray(vocab.node_desc).tobytes(),
        vocab.word_node.astype("<i4").tobytes(), vocab.idf.astype("<f4").tobytes(),
    ])
    header = _HEADER.pack(MAGIC, FORMAT_VERSION, vocab.k, vocab.levels, vocab.n_nodes, vocab.n_words,
                          WEIGHTING_TF_IDF, len(payload), zlib.crc32(payload), 0)
    return header + payload


def save_vocabulary(vocab: Vocabulary, path) -> Path:
    """Write vocab to path atomically (temporary file in the same folder, then rename)."""
    path = Path(path)
    data = vocabulary_bytes(vocab)
    try:
        fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise VocabularyFileError(f"{path}: cannot write vocabulary ({exc.strerror})") from None
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        # mkstemp makes the file private (0600); give it the mode an ordinary new file gets
        os.chmod(tmp, path.stat().st_mode & 0o777 if path.exists() else 0o644)
        os.replace(tmp, path)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        raise VocabularyFileError(f"{path}: cannot write vocabulary ({exc.strerror})") from None
    return path


def vocabulary_from_bytes(data: bytes, name: str = "<bytes>") -> Vocabulary:
    if len(data) < _HEADER.size:
        raise VocabularyFileError(f"{name}: truncated vocabulary file: {len(data)} bytes, shorter than its "
                                  f"{_HEADER.size}-byte header")
    magic, version, k, levels, n_nodes, n_words, weighting, n_payload, crc, _ = _HEADER.unpack_from(data)
    if magic != MAGIC:
        raise VocabularyFileError(f"{name}: not a hetslam vocabulary file (magic {magic!r}, expected {MAGIC!r})")
    if version != FORMAT_VERSION:
        raise VocabularyFileError(f"{name}: vocabulary format version {version} is not supported "
                                  f"(this hetslam reads version {FORMAT_VERSION})")
    if weighting != WEIGHTING_TF_IDF:
        raise VocabularyFileError(f"{name}: unknown weighting code {weighting} (0 = TF-IDF)")
    sizes = _payload_sizes(n_nodes, n_words)
    if n_payload != sum(sizes):
        raise VocabularyFileError(f"{name}: corrupt header: payload of {n_payload} bytes does not fit "
                                  f"{n_nodes} nodes and {n_words} words ({sum(sizes)} bytes)")
    body = memoryview(data)[_HEADER.size:]
    if len(body) < n_payload:
        raise VocabularyFileError(f"{name}: truncated vocabulary file: {len(body)} of {n_payload} payload bytes")
    if len(body) > n_payload:
        raise VocabularyFileError(f"{name}: {len(body) - n_payload} unexpected bytes after the payload")
    if zlib.crc32(body) != crc:
        raise VocabularyFileError(f"{name}: corrupt vocabulary file: payload checksum mismatch")
    offs = np.cumsum([0] + sizes)
    parent = np.frombuffer(body[offs[0]:offs[1]], "<i4").astype(np.int32)
    node_desc = np.frombuffer(body[offs[1]:offs[2]], np.uint8).reshape(n_nodes, DESCRIPTOR_BYTES)
    word_node = np.frombuffer(body[offs[2]:offs[3]], "<i4").astype(np.int32)
    idf = np.frombuffer(body[offs[3]:offs[4]], "<f4").astype(np.float64)
    try:
        return Vocabulary(int(k), int(levels), parent, node_desc, word_node, idf)
    except VocabularyError as exc:
        raise VocabularyFileError(f"{name}: inconsistent vocabulary tree: {exc}") from None


def load_vocabulary(path) -> Vocabulary:
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise VocabularyFileError(f"{path}: vocabulary file does not exist") from None
    except OSError as exc:
        raise VocabularyFileError(f"{path}: cannot read vocabulary file ({exc.strerror})") from None
    return vocabulary_from_bytes(data, str(path))


def default_vocabulary_path() -> Path:
    return Path(str(resources.files("hetslam") / "data" / DEFAULT_VOCABULARY))


def load_default_vocabulary() -> Vocabulary:
    """The vocabulary shipped in hetslam/data (trained on simulator renders; see docs)."""
    return load_vocabulary(default_vocabulary_path())
