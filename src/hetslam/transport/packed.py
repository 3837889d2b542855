"""Packed payloads: a protobuf header message plus its arrays as raw bytes (hetslam.Packed).

Putting a (2000,2) float64 array in a protobuf `bytes` field costs a copy when the message is built,
one when it is serialized, one when it is parsed and one more when numpy copies it out; a packed
payload is built by copying each array once into one buffer, and read with numpy views of the
received bytes (docs/protocol.md, "Packed payloads"). The payload is an ordinary protobuf message

    Packed { bytes header = 1; bytes arrays = 2; bytes pad = 3; }

written in the order header, pad, arrays, with `pad` chosen so that `arrays` starts at a multiple
of 8 bytes and every array inside it at a multiple of 8 too: views of float64 data are aligned.
The encoding names the header's type and the packed version, e.g.
`application/protobuf;hetslam.AccelJob/v2`.
"""

from __future__ import annotations

import math

import numpy as np
from google.protobuf.message import DecodeError, Message

from hetslam.transport import codec
from hetslam.transport.arrays import WIRE_DTYPE_CODES, wire_dtype_of
from hetslam.transport.errors import MalformedMessageError

ALIGN = 8
PACKED_VERSION = 2  # the schema version of a packed AccelJob / AccelResult (v1: plain protobuf)
_TAG_HEADER, _TAG_ARRAYS, _TAG_PAD = 0x0A, 0x12, 0x1A  # fields 1, 2, 3, wire type 2 (length-delimited)
_ZEROS = bytes(ALIGN)
_CODE_OF_NATIVE = {dt: code for code, dt in WIRE_DTYPE_CODES.items()}  # dtype -> wire code, for the fast path


class ArraySink:
    """Collects the arrays of one packed message: `put` fills an Array field with dtype, shape and
    offset and keeps the array for `pack`. Nothing is copied before pack."""

    __slots__ = ("_arrays", "size")

    def __init__(self):
        self._arrays: list[np.ndarray] = []  # in offset order, each padded to ALIGN bytes
        self.size = 0

    def put(self, a, out) -> None:
        arr = a if type(a) is np.ndarray else np.asarray(a)
        code = _CODE_OF_NATIVE.get(arr.dtype)
        if code is None or not arr.flags.c_contiguous:
            code, dt = wire_dtype_of(arr)
            arr = np.ascontiguousarray(arr, dtype=dt)
        out.dtype = code
        out.shape[:] = arr.shape
        out.offset = self.size
        self._arrays.append(arr)
        self.size += -(-arr.nbytes // ALIGN) * ALIGN

    def pack(self, header: Message) -> bytes:
        """-> the payload: header, pad, arrays (one copy of each array, by one bytes.join)."""
        h = header.SerializeToString()
        parts = [bytes((_TAG_HEADER,)), _varint(len(h)), h]
        start = 1 + len(parts[1]) + len(h)
        arrays_tag = bytes((_TAG_ARRAYS,)) + _varint(self.size)
        if (start + len(arrays_tag)) % ALIGN:
            k = (-(start + len(arrays_tag) + 2)) % ALIGN  # a pad field of k zeros takes 2 + k bytes (k < 128)
            parts.append(bytes((_TAG_PAD, k)) + bytes(k))
        parts.append(arrays_tag)
        for arr in self._arrays:
            parts.append(memoryview(arr).cast("B"))
            if arr.nbytes % ALIGN:
                parts.append(_ZEROS[: ALIGN - arr.nbytes % ALIGN])
        return b"".join(parts)


def encode(header: Message, sink: ArraySink) -> tuple[bytes, str]:
    """-> (payload, encoding) of a packed message; pass both to get / reply / put."""
    return sink.pack(header), codec.encoding_of_version(type(header), PACKED_VERSION)



class ArraySource:
    """The `arrays` section of a received packed payload: numpy views (no copies) by Array field."""

    __slots__ = ("buf", "start", "size")

    def __init__(self, buf, start: int, size: int):
        self.buf, self.start, self.size = buf, start, size

    def view(self, msg, name: str) -> np.ndarray:
        dt = WIRE_DTYPE_CODES.get(msg.dtype)
        if dt is None:
            raise MalformedMessageError(f"{name}: dtype code {msg.dtype} is unspecified or unknown")
        dims = tuple(msg.shape)
        off, nbytes = msg.offset, math.prod(dims) * dt.itemsize
        if off % ALIGN or off + nbytes > self.size:
            raise MalformedMessageError(f"{name}: {nbytes} bytes at offset {off} do not lie in the {self.size} bytes of packed arrays")
        return np.ndarray(dims, dt, self.buf, self.start + off)


def decode(payload, encoding, expected: type[Message], writable: bool = False) -> tuple[Message, ArraySource]:
    """Check the encoding names `expected` packed (v2), split the payload, parse the header.

    payload: zenoh.ZBytes, bytes, bytearray or memoryview. writable=True copies the payload once
    into a bytearray so the views may be written to (results handed to callers); otherwise views
    of immutable bytes are read-only (jobs, which the accel contract never modifies).
    """
    codec.check_encoding(encoding, expected, PACKED_VERSION)
    data = codec.payload_bytes(payload)
    if writable and not isinstance(data, bytearray):
        data = bytearray(data)
    fields = _split(data, expected.DESCRIPTOR.full_name)
    if _TAG_HEADER not in fields:
        raise MalformedMessageError(f"{expected.DESCRIPTOR.full_name}/v{PACKED_VERSION}: packed payload without a header")
    h0, h1 = fields[_TAG_HEADER]
    msg = expected()
    try:
        msg.ParseFromString(memoryview(data)[h0:h1])
    except (DecodeError, ValueError, RuntimeError) as exc:
        raise MalformedMessageError(f"{expected.DESCRIPTOR.full_name}/v{PACKED_VERSION}: header of {h1 - h0} bytes does not parse ({exc})") from None
    a0, a1 = fields.get(_TAG_ARRAYS, (0, 0))  # protobuf writers leave an empty `arrays` out
    if a0 % ALIGN:
        # a foreign writer may not align: copy the section so the views are aligned
        data, a0, a1 = bytearray(memoryview(data)[a0:a1]), 0, a1 - a0
    return msg, ArraySource(data, a0, a1 - a0)


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def _split(data, what: str) -> dict[int, tuple[int, int]]:
    """The Packed message's length-delimited fields: tag -> (start, end) in data."""
    fields: dict[int, tuple[int, int]] = {}
    pos, end = 0, len(data)
    while pos < end:
        tag = data[pos]
        pos += 1
        if tag & 0x07 != 2 or tag >> 3 == 0:
            raise MalformedMessageError(f"{what}/v{PACKED_VERSION}: packed payload has a field of wire type {tag & 7} at byte {pos - 1}")
        n, shift = 0, 0
        while True:
            if pos >= end or shift > 63:
                raise MalformedMessageError(f"{what}/v{PACKED_VERSION}: packed payload ends inside a field length")
            b = data[pos]
            pos += 1
            n |= (b & 0x7F) << shift
            shift += 7
            if not b & 0x80:
                break
        if pos + n > end:
            raise MalformedMessageError(f"{what}/v{PACKED_VERSION}: field {tag >> 3} of {n} bytes runs past the {end}-byte payload")
        fields[tag] = (pos, pos + n)
        pos += n
    return fields

