from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class Image(_message.Message):
    __slots__ = ("encoding", "width", "height", "data")
    class Encoding(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
        __slots__ = ()
        ENCODING_UNSPECIFIED: _ClassVar[Image.Encoding]
        PNG: _ClassVar[Image.Encoding]
        MONO8: _ClassVar[Image.Encoding]
        BGR8: _ClassVar[Image.Encoding]
        RGB8: _ClassVar[Image.Encoding]
    ENCODING_UNSPECIFIED: Image.Encoding
    PNG: Image.Encoding
    MONO8: Image.Encoding
    BGR8: Image.Encoding
    RGB8: Image.Encoding
    ENCODING_FIELD_NUMBER: _ClassVar[int]
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    HEIGHT_FIELD_NUMBER: _ClassVar[int]
    DATA_FIELD_NUMBER: _ClassVar[int]
    encoding: Image.Encoding
    width: int
    height: int
    data: bytes
    def __init__(self, encoding: _Optional[_Union[Image.Encoding, str]] = ..., width: _Optional[int] = ..., height: _Optional[int] = ..., data: _Optional[bytes] = ...) -> None: ...

class Frame(_message.Message):
    __slots__ = ("run", "index", "timestamp", "image", "last")
    RUN_FIELD_NUMBER: _ClassVar[int]
    INDEX_FIELD_NUMBER: _ClassVar[int]
    TIMESTAMP_FIELD_NUMBER: _ClassVar[int]
    IMAGE_FIELD_NUMBER: _ClassVar[int]
    LAST_FIELD_NUMBER: _ClassVar[int]
    run: str
    index: int
    timestamp: float
    image: Image
    last: bool
    def __init__(self, run: _Optional[str] = ..., index: _Optional[int] = ..., timestamp: _Optional[float] = ..., image: _Optional[_Union[Image, _Mapping]] = ..., last: _Optional[bool] = ...) -> None: ...
