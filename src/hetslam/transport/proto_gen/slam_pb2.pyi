from hetslam.transport.proto_gen import common_pb2 as _common_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class TrackingState(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    TRACKING_STATE_UNSPECIFIED: _ClassVar[TrackingState]
    SYSTEM_NOT_READY: _ClassVar[TrackingState]
    NO_IMAGES_YET: _ClassVar[TrackingState]
    NOT_INITIALIZED: _ClassVar[TrackingState]
    OK: _ClassVar[TrackingState]
    LOST: _ClassVar[TrackingState]
    INITIALIZING: _ClassVar[TrackingState]
    DROPPED: _ClassVar[TrackingState]
TRACKING_STATE_UNSPECIFIED: TrackingState
SYSTEM_NOT_READY: TrackingState
NO_IMAGES_YET: TrackingState
NOT_INITIALIZED: TrackingState
OK: TrackingState
LOST: TrackingState
INITIALIZING: TrackingState
DROPPED: TrackingState

class KeyframeState(_message.Message):
    __slots__ = ("id", "frame_index", "timestamp", "T_cw", "uv", "uvu", "octave", "angle", "desc", "point_ids", "parent")
    ID_FIELD_NUMBER: _ClassVar[int]
    FRAME_INDEX_FIELD_NUMBER: _ClassVar[int]
    TIMESTAMP_FIELD_NUMBER: _ClassVar[int]
    T_CW_FIELD_NUMBER: _ClassVar[int]
    UV_FIELD_NUMBER: _ClassVar[int]
    UVU_FIELD_NUMBER: _ClassVar[int]
    OCTAVE_FIELD_NUMBER: _ClassVar[int]
    ANGLE_FIELD_NUMBER: _ClassVar[int]
    DESC_FIELD_NUMBER: _ClassVar[int]
    POINT_IDS_FIELD_NUMBER: _ClassVar[int]
    PARENT_FIELD_NUMBER: _ClassVar[int]
    id: int
    frame_index: int
    timestamp: float
    T_cw: _common_pb2.Transform
    uv: _common_pb2.Array
    uvu: _common_pb2.Array
    octave: _common_pb2.Array
    angle: _common_pb2.Array
    desc: _common_pb2.Array
    point_ids: _common_pb2.Array
    parent: int
    def __init__(self, id: _Optional[int] = ..., frame_index: _Optional[int] = ..., timestamp: _Optional[float] = ..., T_cw: _Optional[_Union[_common_pb2.Transform, _Mapping]] = ..., uv: _Optional[_Union[_common_pb2.Array, _Mapping]] = ..., uvu: _Optional[_Union[_common_pb2.Array, _Mapping]] = ..., octave: _Optional[_Union[_common_pb2.Array, _Mapping]] = ..., angle: _Optional[_Union[_common_pb2.Array, _Mapping]] = ..., desc: _Optional[_Union[_common_pb2.Array, _Mapping]] = ..., point_ids: _Optional[_Union[_common_pb2.Array, _Mapping]] = ..., parent: _Optional[int] = ...) -> None: ...

class MapPointState(_message.Message):
    __slots__ = ("id", "pos", "desc", "normal", "min_dist", "max_dist", "first_kf", "ref_kf")
    ID_FIELD_NUMBER: _ClassVar[int]
    POS_FIELD_NUMBER: _ClassVar[int]
    DESC_FIELD_NUMBER: _ClassVar[int]
    NORMAL_FIELD_NUMBER: _ClassVar[int]
    MIN_DIST_FIELD_NUMBER: _ClassVar[int]
    MAX_DIST_FIELD_NUMBER: _ClassVar[int]
    FIRST_KF_FIELD_NUMBER: _ClassVar[int]
    REF_KF_FIELD_NUMBER: _ClassVar[int]
    id: int
    pos: _containers.RepeatedScalarFieldContainer[float]
    desc: bytes
    normal: _containers.RepeatedScalarFieldContainer[float]
    min_dist: float
    max_dist: float
    first_kf: int
    ref_kf: int
    def __init__(self, id: _Optional[int] = ..., pos: _Optional[_Iterable[float]] = ..., desc: _Optional[bytes] = ..., normal: _Optional[_Iterable[float]] = ..., min_dist: _Optional[float] = ..., max_dist: _Optional[float] = ..., first_kf: _Optional[int] = ..., ref_kf: _Optional[int] = ...) -> None: ...

class NewKeyframe(_message.Message):
    __slots__ = ("run", "keyframe", "visible_delta", "found_delta")
    class VisibleDeltaEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: int
        value: int
        def __init__(self, key: _Optional[int] = ..., value: _Optional[int] = ...) -> None: ...
    class FoundDeltaEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: int
        value: int
        def __init__(self, key: _Optional[int] = ..., value: _Optional[int] = ...) -> None: ...
    RUN_FIELD_NUMBER: _ClassVar[int]
    KEYFRAME_FIELD_NUMBER: _ClassVar[int]
    VISIBLE_DELTA_FIELD_NUMBER: _ClassVar[int]
    FOUND_DELTA_FIELD_NUMBER: _ClassVar[int]
    run: str
    keyframe: KeyframeState
    visible_delta: _containers.ScalarMap[int, int]
    found_delta: _containers.ScalarMap[int, int]
    def __init__(self, run: _Optional[str] = ..., keyframe: _Optional[_Union[KeyframeState, _Mapping]] = ..., visible_delta: _Optional[_Mapping[int, int]] = ..., found_delta: _Optional[_Mapping[int, int]] = ...) -> None: ...

class InitialMap(_message.Message):
    __slots__ = ("run", "keyframes", "points", "image_width", "image_height")
    RUN_FIELD_NUMBER: _ClassVar[int]
    KEYFRAMES_FIELD_NUMBER: _ClassVar[int]
    POINTS_FIELD_NUMBER: _ClassVar[int]
    IMAGE_WIDTH_FIELD_NUMBER: _ClassVar[int]
    IMAGE_HEIGHT_FIELD_NUMBER: _ClassVar[int]
    run: str
    keyframes: _containers.RepeatedCompositeFieldContainer[KeyframeState]
    points: _containers.RepeatedCompositeFieldContainer[MapPointState]
    image_width: int
    image_height: int
    def __init__(self, run: _Optional[str] = ..., keyframes: _Optional[_Iterable[_Union[KeyframeState, _Mapping]]] = ..., points: _Optional[_Iterable[_Union[MapPointState, _Mapping]]] = ..., image_width: _Optional[int] = ..., image_height: _Optional[int] = ...) -> None: ...

class ResetMap(_message.Message):
    __slots__ = ("run",)
    RUN_FIELD_NUMBER: _ClassVar[int]
    run: str
    def __init__(self, run: _Optional[str] = ...) -> None: ...

class MapUpdate(_message.Message):
    __slots__ = ("run", "seq", "keyframes", "points", "removed_points", "removed_keyframes", "replaced_points", "processed_keyframe", "map_missing")
    class ReplacedPointsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: int
        value: int
        def __init__(self, key: _Optional[int] = ..., value: _Optional[int] = ...) -> None: ...
    RUN_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    KEYFRAMES_FIELD_NUMBER: _ClassVar[int]
    POINTS_FIELD_NUMBER: _ClassVar[int]
    REMOVED_POINTS_FIELD_NUMBER: _ClassVar[int]
    REMOVED_KEYFRAMES_FIELD_NUMBER: _ClassVar[int]
    REPLACED_POINTS_FIELD_NUMBER: _ClassVar[int]
    PROCESSED_KEYFRAME_FIELD_NUMBER: _ClassVar[int]
    MAP_MISSING_FIELD_NUMBER: _ClassVar[int]
    run: str
    seq: int
    keyframes: _containers.RepeatedCompositeFieldContainer[KeyframeState]
    points: _containers.RepeatedCompositeFieldContainer[MapPointState]
    removed_points: _containers.RepeatedScalarFieldContainer[int]
    removed_keyframes: _containers.RepeatedScalarFieldContainer[int]
    replaced_points: _containers.ScalarMap[int, int]
    processed_keyframe: int
    map_missing: bool
    def __init__(self, run: _Optional[str] = ..., seq: _Optional[int] = ..., keyframes: _Optional[_Iterable[_Union[KeyframeState, _Mapping]]] = ..., points: _Optional[_Iterable[_Union[MapPointState, _Mapping]]] = ..., removed_points: _Optional[_Iterable[int]] = ..., removed_keyframes: _Optional[_Iterable[int]] = ..., replaced_points: _Optional[_Mapping[int, int]] = ..., processed_keyframe: _Optional[int] = ..., map_missing: _Optional[bool] = ...) -> None: ...

class Pose(_message.Message):
    __slots__ = ("run", "frame_index", "timestamp", "T_wc", "state", "reason", "is_keyframe", "keyframe_id", "ref_kf", "T_cr")
    RUN_FIELD_NUMBER: _ClassVar[int]
    FRAME_INDEX_FIELD_NUMBER: _ClassVar[int]
    TIMESTAMP_FIELD_NUMBER: _ClassVar[int]
    T_WC_FIELD_NUMBER: _ClassVar[int]
    STATE_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    IS_KEYFRAME_FIELD_NUMBER: _ClassVar[int]
    KEYFRAME_ID_FIELD_NUMBER: _ClassVar[int]
    REF_KF_FIELD_NUMBER: _ClassVar[int]
    T_CR_FIELD_NUMBER: _ClassVar[int]
    run: str
    frame_index: int
    timestamp: float
    T_wc: _common_pb2.Transform
    state: TrackingState
    reason: str
    is_keyframe: bool
    keyframe_id: int
    ref_kf: int
    T_cr: _common_pb2.Transform
    def __init__(self, run: _Optional[str] = ..., frame_index: _Optional[int] = ..., timestamp: _Optional[float] = ..., T_wc: _Optional[_Union[_common_pb2.Transform, _Mapping]] = ..., state: _Optional[_Union[TrackingState, str]] = ..., reason: _Optional[str] = ..., is_keyframe: _Optional[bool] = ..., keyframe_id: _Optional[int] = ..., ref_kf: _Optional[int] = ..., T_cr: _Optional[_Union[_common_pb2.Transform, _Mapping]] = ...) -> None: ...

class TrackerStatus(_message.Message):
    __slots__ = ("run", "state", "reason", "frames_seen", "frames_lost", "keyframes", "map_points", "last_frame_index", "timestamp", "frames_dropped", "keyframes_pending")
    RUN_FIELD_NUMBER: _ClassVar[int]
    STATE_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    FRAMES_SEEN_FIELD_NUMBER: _ClassVar[int]
    FRAMES_LOST_FIELD_NUMBER: _ClassVar[int]
    KEYFRAMES_FIELD_NUMBER: _ClassVar[int]
    MAP_POINTS_FIELD_NUMBER: _ClassVar[int]
    LAST_FRAME_INDEX_FIELD_NUMBER: _ClassVar[int]
    TIMESTAMP_FIELD_NUMBER: _ClassVar[int]
    FRAMES_DROPPED_FIELD_NUMBER: _ClassVar[int]
    KEYFRAMES_PENDING_FIELD_NUMBER: _ClassVar[int]
    run: str
    state: TrackingState
    reason: str
    frames_seen: int
    frames_lost: int
    keyframes: int
    map_points: int
    last_frame_index: int
    timestamp: float
    frames_dropped: int
    keyframes_pending: int
    def __init__(self, run: _Optional[str] = ..., state: _Optional[_Union[TrackingState, str]] = ..., reason: _Optional[str] = ..., frames_seen: _Optional[int] = ..., frames_lost: _Optional[int] = ..., keyframes: _Optional[int] = ..., map_points: _Optional[int] = ..., last_frame_index: _Optional[int] = ..., timestamp: _Optional[float] = ..., frames_dropped: _Optional[int] = ..., keyframes_pending: _Optional[int] = ...) -> None: ...
