"""numpy arrays and rigid transforms <-> their wire form (hetslam.Array, hetslam.Transform).

Arrays travel as C-order little-endian bytes with their shape and dtype, so a (2000,2) float64
array is 32000 bytes plus a few of header, and decoding is one np.frombuffer (no per-element work).
In a packed payload (hetslam.transport.packed) an Array holds an offset instead of its bytes;
`array_from_proto(..., source=)` then gives a view of the received payload.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from hetslam.transport.errors import MalformedMessageError
from hetslam.transport.proto_gen import common_pb2

_DTYPES = {
    common_pb2.Array.FLOAT64: np.dtype("<f8"),
    common_pb2.Array.FLOAT32: np.dtype("<f4"),
    common_pb2.Array.INT32: np.dtype("<i4"),
    common_pb2.Array.INT64: np.dtype("<i8"),
    common_pb2.Array.UINT8: np.dtype("u1"),
    common_pb2.Array.BOOL: np.dtype("?"),
}
_CODES_BY_KIND = {(dt.kind, dt.itemsize): code for code, dt in _DTYPES.items()}
WIRE_DTYPE_CODES = _DTYPES  # wire code -> numpy dtype (little-endian)


def wire_dtype_of(arr: np.ndarray) -> tuple[int, np.dtype]:
    """-> (wire code, little-endian numpy dtype) of an array's dtype; MalformedMessageError if none."""
    code = _CODES_BY_KIND.get((arr.dtype.kind, arr.dtype.itemsize))
    if code is None:
        raise MalformedMessageError(f"array of dtype {arr.dtype} has no wire form (float64, float32, int32, int64, uint8, bool)")
    return code, _DTYPES[code]


def array_to_proto(a: np.ndarray, out: common_pb2.Array | None = None, sink=None) -> common_pb2.Array:
    """Any float64/float32/int32/int64/uint8/bool array -> hetslam.Array (others are refused).
    With a packed.ArraySink the bytes go to the sink and the Array gets their offset."""
    msg = common_pb2.Array() if out is None else out
    if sink is not None:
        sink.put(a, msg)
        return msg
    arr = np.asarray(a)
    code, _ = wire_dtype_of(arr)
    msg.dtype = code
    msg.shape[:] = arr.shape
    msg.data = np.ascontiguousarray(arr, dtype=_DTYPES[code]).tobytes()
    return msg


def array_from_proto(
    msg: common_pb2.Array,
    name: str,
    dtype: str | np.dtype | None = None,
    shape: tuple[int | None, ...] | None = None,
    source=None,
) -> np.ndarray:
    """hetslam.Array -> a writable numpy array, checked against an expected dtype and shape.

    `shape` may hold None for a free dimension, e.g. (None, 2). Every mismatch is a
    MalformedMessageError naming the field `name`. With a packed.ArraySource, an Array that has an
    offset is a view of the payload (writable when the source is), one with inline data is copied.
    """
    if source is not None and msg.HasField("offset"):
        if msg.data:
            raise MalformedMessageError(f"{name}: has both inline data and a packed offset")
        arr = source.view(msg, name)
        _check_expected(arr, name, dtype, shape)
        return arr if dtype is None or arr.dtype == dtype else arr.astype(dtype)
    wire_dtype = _DTYPES.get(msg.dtype)
    if wire_dtype is None:
        raise MalformedMessageError(f"{name}: dtype code {msg.dtype} is unspecified or unknown")
    if dtype is not None and np.dtype(dtype).kind != wire_dtype.kind:
        raise MalformedMessageError(f"{name}: dtype {wire_dtype.name}, expected {np.dtype(dtype).name}")
    dims = tuple(int(d) for d in msg.shape)
    n = int(np.prod(dims, dtype=np.int64)) if dims else 1
    if len(msg.data) != n * wire_dtype.itemsize:
        raise MalformedMessageError(
            f"{name}: {len(msg.data)} bytes of data for shape {dims} {wire_dtype.name} ({n * wire_dtype.itemsize} expected)"
        )
    arr = np.frombuffer(msg.data, dtype=wire_dtype).reshape(dims)
    _check_expected(arr, name, None, shape)
    arr = arr.copy()
    if dtype is not None:
        arr = arr.astype(np.dtype(dtype), copy=False)
    return arr


def _check_expected(arr: np.ndarray, name: str, dtype, shape) -> None:
    if dtype is not None and np.dtype(dtype).kind != arr.dtype.kind:
        raise MalformedMessageError(f"{name}: dtype {arr.dtype.name}, expected {np.dtype(dtype).name}")
    if shape is not None:
        dims = arr.shape
        if len(dims) != len(shape) or any(want is not None and want != got for want, got in zip(shape, dims)):
            want = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
            raise MalformedMessageError(f"{name}: shape {dims}, expected {want}")


def optional_array(parent, field: str, name: str, **expect) -> np.ndarray | None:
    """The array in `parent.field`, or None when the field is absent."""
    return array_from_proto(getattr(parent, field), name, **expect) if parent.HasField(field) else None


ROTATION_TOLERANCE = 1e-6


def transform_to_proto(T: np.ndarray, form: str = "matrix", out: common_pb2.Transform | None = None) -> common_pb2.Transform:
    """A 4x4 rigid transform -> hetslam.Transform, as 16 doubles ("matrix") or quaternion + t ("quat")."""
    T = _check_rigid(np.asarray(T, dtype=np.float64), "transform")
    msg = common_pb2.Transform() if out is None else out
    if form == "matrix":
        msg.matrix.m[:] = T.reshape(-1).tolist()
    elif form == "quat":
        qx, qy, qz, qw = Rotation.from_matrix(T[:3, :3]).as_quat()  # scalar-last, as TUM files
        msg.quat.CopyFrom(common_pb2.QuatTranslation(qx=qx, qy=qy, qz=qz, qw=qw, tx=T[0, 3], ty=T[1, 3], tz=T[2, 3]))
    else:
        raise MalformedMessageError(f"transform form {form!r} is not 'matrix' or 'quat'")
    return msg


def transform_from_proto(msg: common_pb2.Transform, name: str) -> np.ndarray:
    """hetslam.Transform (either form) -> 4x4 float64, checked to be a rigid transform."""
    form = msg.WhichOneof("form")
    if form == "matrix":
        if len(msg.matrix.m) != 16:
            raise MalformedMessageError(f"{name}: matrix has {len(msg.matrix.m)} values, expected 16 (row-major 4x4)")
        T = np.array(msg.matrix.m, dtype=np.float64).reshape(4, 4)
    elif form == "quat":
        q = msg.quat
        quat = np.array([q.qx, q.qy, q.qz, q.qw])
        norm = np.linalg.norm(quat)
        if not np.isfinite(norm) or abs(norm - 1.0) > 1e-6:
            raise MalformedMessageError(f"{name}: quaternion norm {norm}, expected 1")
        T = np.eye(4)
        T[:3, :3] = Rotation.from_quat(quat).as_matrix()
        T[:3, 3] = [q.tx, q.ty, q.tz]
    else:
        raise MalformedMessageError(f"{name}: transform has neither matrix nor quat")
    return _check_rigid(T, name)


def _check_rigid(T: np.ndarray, name: str) -> np.ndarray:
    if T.shape != (4, 4):
        raise MalformedMessageError(f"{name}: shape {T.shape}, expected (4, 4)")
    if not np.isfinite(T).all():
        raise MalformedMessageError(f"{name}: NaN or Inf entries")
    if not np.allclose(T[3], [0, 0, 0, 1], atol=ROTATION_TOLERANCE):
        raise MalformedMessageError(f"{name}: last row {T[3].tolist()}, expected [0, 0, 0, 1]")
    R = T[:3, :3]
    err = np.abs(R @ R.T - np.eye(3)).max()
    if err > ROTATION_TOLERANCE or np.linalg.det(R) < 0:
        raise MalformedMessageError(f"{name}: rotation part is not a rotation (|R R^T - I| = {err:.2e}, det {np.linalg.det(R):.3f})")
    return T
