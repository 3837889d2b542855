"""Loop closing and relocalization building blocks (ORB-SLAM2 KeyFrameDatabase, LoopClosing::DetectLoop
consistency, ORBmatcher::SearchByBoW and SearchBySim3, Optimizer::OptimizeSim3); the essential-graph optimization is
hetslam.optimize.essential_graph."""

from hetslam.loop.bow_matching import NN_RATIO, TH_LOW, search_by_bow
from hetslam.loop.consistency import CONSISTENCY_THRESHOLD, ConsistentGroup, check_consistency
from hetslam.loop.database import KeyFrameDatabase, KeyFrameDatabaseError, loop_min_score
from hetslam.loop.sim3_refine import Sim3Refinement, refine_sim3, sim3_reprojection_chi2
from hetslam.loop.sim3_search import Sim3SearchSide, search_by_sim3

__all__ = ["CONSISTENCY_THRESHOLD", "ConsistentGroup", "KeyFrameDatabase", "KeyFrameDatabaseError", "NN_RATIO",
           "Sim3Refinement", "Sim3SearchSide", "TH_LOW", "check_consistency", "loop_min_score", "refine_sim3", "search_by_bow",
           "search_by_sim3", "sim3_reprojection_chi2"]
