"""Trajectory accuracy with evo: Sim(3)-aligned ATE, RPE, and a top-view plot."""

from hetslam.eval.evaluate import MIN_MATCHED_POSES, EvaluationError, associate, evaluate
from hetslam.eval.plot import plot_result, plot_trajectories, top_view_axes

__all__ = ["MIN_MATCHED_POSES", "EvaluationError", "associate", "evaluate", "plot_result", "plot_trajectories",
           "top_view_axes"]
