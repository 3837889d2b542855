"""Map data: keyframes, map points, covisibility, spanning tree, and the tracker<->mapper messages."""

from hetslam.map.entities import KeyFrame, MapPoint
from hetslam.map.ids import MAPPER, TRACKER, IdAllocator
from hetslam.map.map import Map
from hetslam.map.messages import InitialMap, KeyFrameState, MapUpdate, NewKeyFrame, PointState, ResetMap
from hetslam.map.pyramid import ScalePyramid

__all__ = [
    "KeyFrame", "MapPoint", "Map", "ScalePyramid", "IdAllocator", "TRACKER", "MAPPER",
    "InitialMap", "KeyFrameState", "MapUpdate", "NewKeyFrame", "PointState", "ResetMap",
]
