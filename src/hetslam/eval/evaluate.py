"""Accuracy of an estimated trajectory against ground truth with evo (the library, not its CLI).

Both are read by hetslam.io.trajectory (TUM, KITTI or EuRoC, detected), associated by timestamp
(evo.core.sync) or, where a file has no stamps (KITTI), by index; the estimate is Sim(3)-aligned to
the ground truth (Umeyama with scale: a monocular trajectory has an arbitrary scale); then APE
(= ATE) and RPE over consecutive matched poses, both on the translation part.
"""

from __future__ import annotations

import copy
import math
import os
from pathlib import Path

import numpy as np
from evo.core import metrics, sync
from evo.core.geometry import GeometryException
from evo.core.trajectory import PoseTrajectory3D

from hetslam.errors import HetslamError
from hetslam.io.trajectory import detect_format, read_trajectory

MIN_MATCHED_POSES = 3  # a Sim(3) alignment needs at least three non-collinear positions


class EvaluationError(HetslamError):
    """Trajectories cannot be compared: missing files, too few matched poses, degenerate alignment."""


def _kitti_times_for(gt_path: Path) -> Path | None:
    """times.txt of a KITTI ground-truth file: dataset/poses/NN.txt -> dataset/sequences/NN/times.txt."""
    for p in (gt_path.parent.parent / "sequences" / gt_path.stem / "times.txt", gt_path.parent / "times.txt"):
        if p.is_file():
            return p
    return None


def _load(path: Path, role: str) -> tuple[np.ndarray, np.ndarray, str]:
    if not path.exists():
        raise EvaluationError(f"{path}: {role} file not found")
    fmt = detect_format(path)
    stamps, T = read_trajectory(path, fmt)
    return stamps, T, fmt


def _to_evo(stamps: np.ndarray, T: np.ndarray) -> PoseTrajectory3D:
    return PoseTrajectory3D(poses_se3=list(T), timestamps=np.asarray(stamps, dtype=np.float64))


def associate(est_path: Path, gt_path: Path, max_diff: float = 0.01, gt_times: Path | None = None):
    """(gt PoseTrajectory3D, est PoseTrajectory3D, how) with pose i of one matched to pose i of the other."""
    s_est, T_est, f_est = _load(est_path, "trajectory")
    s_gt, T_gt, f_gt = _load(gt_path, "ground-truth")
    if f_gt == "kitti":
        times = gt_times or _kitti_times_for(gt_path)
        if times is not None and f_est != "kitti":
            t = np.loadtxt(times, ndmin=1)
            if len(t) < len(T_gt):
                raise EvaluationError(f"{times}: {len(t)} timestamps for {len(T_gt)} ground-truth poses in {gt_path}")
            s_gt = t[: len(T_gt)]
            f_gt = "kitti+times"
    if f_est == "kitti" or f_gt == "kitti":
        # no stamps on one side: pose i is frame i (KITTI's convention, also for a subsequence from 0)
        n = min(len(T_est), len(T_gt))
        idx = np.arange(n, dtype=np.float64)
        return _to_evo(idx, T_gt[:n]), _to_evo(idx, T_est[:n]), "index"
    try:
        gt, est = sync.associate_trajectories(_to_evo(s_gt, T_gt), _to_evo(s_est, T_est), max_diff=max_diff)
    except sync.SyncException as exc:
        raise EvaluationError(f"{est_path} vs {gt_path}: no poses matched by timestamp within {max_diff} s ({exc})") from None
    return gt, est, "timestamps"


def _stats(metric) -> dict[str, float]:
    s = metric.get_all_statistics()
    return {k: float(s[k]) for k in ("rmse", "mean", "median", "max")}


def evaluate(trajectory_path: str | os.PathLike, groundtruth_path: str | os.PathLike, max_diff: float = 0.01,
             gt_times: str | os.PathLike | None = None, correct_scale: bool = True, keep_aligned: bool = False) -> dict:
    """Sim(3)-aligned ATE and RPE. Returns a JSON-ready dict (see docs/evaluation.md); with keep_aligned
    it also holds "_gt" and "_est_aligned" (evo trajectories) for plotting."""
    est_path, gt_path = Path(trajectory_path), Path(groundtruth_path)
    gt, est, how = associate(est_path, gt_path, max_diff, Path(gt_times) if gt_times else None)
    n = est.num_poses
    if n < MIN_MATCHED_POSES:
        raise EvaluationError(
            f"{est_path} vs {gt_path}: only {n} poses matched (by {how}"
            + (f", max time difference {max_diff} s" if how == "timestamps" else "")
            + f"), need at least {MIN_MATCHED_POSES}"
        )
    aligned = copy.deepcopy(est)
    try:
        rotation, translation, scale = aligned.align(gt, correct_scale=correct_scale)
    except GeometryException as exc:
        raise EvaluationError(f"{est_path} vs {gt_path}: Sim(3) alignment failed ({exc}); "
                              "is one of the trajectories standing still?") from None
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((gt, aligned))
    ate = _stats(ape)
    rpe_t = metrics.RPE(metrics.PoseRelation.translation_part, delta=1, delta_unit=metrics.Unit.frames, all_pairs=False)
    rpe_t.process_data((gt, aligned))
    rpe_r = metrics.RPE(metrics.PoseRelation.rotation_angle_deg, delta=1, delta_unit=metrics.Unit.frames, all_pairs=False)
    rpe_r.process_data((gt, aligned))
    length = float(gt.path_length)
    result = {
        "trajectory": str(est_path),
        "groundtruth": str(gt_path),
        "association": how,
        "matched_poses": int(n),
        "ate_rmse_m": ate["rmse"],
        "ate_mean_m": ate["mean"],
        "ate_median_m": ate["median"],
        "ate_max_m": ate["max"],
        "path_length_m": length,
        "ate_percent": ate["rmse"] / length * 100.0 if length > 0 else None,
        "rpe_trans_rmse": float(rpe_t.get_statistic(metrics.StatisticsType.rmse)),
        "rpe_rot_rmse_deg": float(rpe_r.get_statistic(metrics.StatisticsType.rmse)),
        "scale": float(scale),
        "alignment": "sim3" if correct_scale else "se3",
    }
    for k, v in result.items():
        if isinstance(v, float) and not math.isfinite(v):
            result[k] = None  # JSON has no NaN
    if keep_aligned:
        result["_gt"], result["_est_aligned"] = gt, aligned
    return result
