from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class Array(_message.Message):
    __slots__ = ("dtype", "shape", "data", "offset")
    class DType(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
        __slots__ = ()
        DTYPE_UNSPECIFIED: _ClassVar[Array.DType]
        FLOAT64: _ClassVar[Array.DType]
        FLOAT32: _ClassVar[Array.DType]
        INT32: _ClassVar[Array.DType]
        INT64: _ClassVar[Array.DType]
        UINT8: _ClassVar[Array.DType]
        BOOL: _ClassVar[Array.DType]
    DTYPE_UNSPECIFIED: Array.DType
    FLOAT64: Array.DType
    FLOAT32: Array.DType
    INT32: Array.DType
    INT64: Array.DType
    UINT8: Array.DType
    BOOL: Array.DType
    DTYPE_FIELD_NUMBER: _ClassVar[int]
    SHAPE_FIELD_NUMBER: _ClassVar[int]
    DATA_FIELD_NUMBER: _ClassVar[int]
    OFFSET_FIELD_NUMBER: _ClassVar[int]
    dtype: Array.DType
    shape: _containers.RepeatedScalarFieldContainer[int]
    data: bytes
    offset: int
    def __init__(self, dtype: _Optional[_Union[Array.DType, str]] = ..., shape: _Optional[_Iterable[int]] = ..., data: _Optional[bytes] = ..., offset: _Optional[int] = ...) -> None: ...

class Packed(_message.Message):
    __slots__ = ("header", "arrays", "pad")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    ARRAYS_FIELD_NUMBER: _ClassVar[int]
    PAD_FIELD_NUMBER: _ClassVar[int]
    header: bytes
    arrays: bytes
    pad: bytes
    def __init__(self, header: _Optional[bytes] = ..., arrays: _Optional[bytes] = ..., pad: _Optional[bytes] = ...) -> None: ...

class Matrix4(_message.Message):
    __slots__ = ("m",)
    M_FIELD_NUMBER: _ClassVar[int]
    m: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, m: _Optional[_Iterable[float]] = ...) -> None: ...

class QuatTranslation(_message.Message):
    __slots__ = ("qx", "qy", "qz", "qw", "tx", "ty", "tz")
    QX_FIELD_NUMBER: _ClassVar[int]
    QY_FIELD_NUMBER: _ClassVar[int]
    QZ_FIELD_NUMBER: _ClassVar[int]
    QW_FIELD_NUMBER: _ClassVar[int]
    TX_FIELD_NUMBER: _ClassVar[int]
    TY_FIELD_NUMBER: _ClassVar[int]
    TZ_FIELD_NUMBER: _ClassVar[int]
    qx: float
    qy: float
    qz: float
    qw: float
    tx: float
    ty: float
    tz: float
    def __init__(self, qx: _Optional[float] = ..., qy: _Optional[float] = ..., qz: _Optional[float] = ..., qw: _Optional[float] = ..., tx: _Optional[float] = ..., ty: _Optional[float] = ..., tz: _Optional[float] = ...) -> None: ...

class Transform(_message.Message):
    __slots__ = ("matrix", "quat")
    MATRIX_FIELD_NUMBER: _ClassVar[int]
    QUAT_FIELD_NUMBER: _ClassVar[int]
    matrix: Matrix4
    quat: QuatTranslation
    def __init__(self, matrix: _Optional[_Union[Matrix4, _Mapping]] = ..., quat: _Optional[_Union[QuatTranslation, _Mapping]] = ...) -> None: ...
