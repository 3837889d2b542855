"""Edges of the system: ORB-SLAM2 settings files, dataset layouts, trajectory file formats."""

from hetslam.io.datasets import Dataset, Frame, ImageListDataset, VideoDataset, open_dataset
from hetslam.io.settings import OrbSettings, Settings, available_settings, find_settings, load_settings
from hetslam.io.trajectory import (
    FORMATS,
    TrajectoryError,
    TrajectoryWriter,
    detect_format,
    read_trajectory,
    write_trajectory,
)

__all__ = [
    "Dataset", "Frame", "ImageListDataset", "VideoDataset", "open_dataset",
    "OrbSettings", "Settings", "available_settings", "find_settings", "load_settings",
    "FORMATS", "TrajectoryError", "TrajectoryWriter", "detect_format", "read_trajectory", "write_trajectory",
]
