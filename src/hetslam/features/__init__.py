"""ORB features and matchers after ORB-SLAM2 (ORBextractor, ORBmatcher) as vectorized array functions."""

from hetslam.features.errors import FeatureError
from hetslam.features.grid import FeatureGrid
from hetslam.features.distance import hamming, hamming_matrix, hamming_pairs, hamming_rows
from hetslam.features.keypoints import Keypoints, undistort_keypoints
from hetslam.features.matching import (
    TH_HIGH,
    TH_LOW,
    match_by_descriptors,
    search_by_projection,
    search_for_initialization,
)
from hetslam.features.orb_extractor import ORBExtractor
from hetslam.features.rotation import HISTO_LENGTH, rotation_consistent
from hetslam.features.triangulation_search import search_for_triangulation, search_for_triangulation_knn

__all__ = [
    "FeatureError", "FeatureGrid", "HISTO_LENGTH", "Keypoints", "ORBExtractor", "TH_HIGH", "TH_LOW",
    "hamming", "hamming_matrix", "hamming_pairs", "hamming_rows", "match_by_descriptors", "rotation_consistent",
    "search_by_projection", "search_for_initialization", "search_for_triangulation", "search_for_triangulation_knn", "undistort_keypoints",
]
