"""Top-view plot of a Sim(3)-aligned estimate against the ground truth (PNG, matplotlib Agg)."""

from __future__ import annotations

import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: no display on servers or in CI
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

AXIS_NAMES = "xyz"


def top_view_axes(positions: np.ndarray) -> tuple[int, int]:
    """The two axes of largest spread. For camera-convention data (y down, KITTI, the simulator)
    that is x-z, the top view; for z-up worlds (EuRoC ground truth) it is x-y."""
    spread = np.ptp(positions, axis=0)
    drop = int(np.argmin(spread))
    a, b = [i for i in range(3) if i != drop]
    return a, b


def plot_trajectories(gt_xyz: np.ndarray, est_xyz: np.ndarray, path: str | os.PathLike, title: str = "",
                      subtitle: str = "") -> Path:
    """Write a PNG of both trajectories in the top view, with the error of each matched pose drawn."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    a, b = top_view_axes(gt_xyz)
    fig, ax = plt.subplots(figsize=(7, 6), dpi=110)
    step = max(1, len(gt_xyz) // 150)  # a readable number of error segments
    for g, e in zip(gt_xyz[::step], est_xyz[::step]):
        ax.plot([g[a], e[a]], [g[b], e[b]], color="tab:red", lw=0.5, alpha=0.5)
    ax.plot(gt_xyz[:, a], gt_xyz[:, b], "--", color="black", lw=1.5, label="ground truth")
    ax.plot(est_xyz[:, a], est_xyz[:, b], "-", color="tab:blue", lw=1.2, label="estimate (Sim(3)-aligned)")
    ax.plot(gt_xyz[0, a], gt_xyz[0, b], "o", color="tab:green", label="start")
    ax.set_xlabel(f"{AXIS_NAMES[a]} [m]")
    ax.set_ylabel(f"{AXIS_NAMES[b]} [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title + ("\n" + subtitle if subtitle else ""), fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_result(result: dict, path: str | os.PathLike) -> Path:
    """Plot from evaluate(..., keep_aligned=True)."""
    gt, est = result["_gt"], result["_est_aligned"]
    pct = f"{result['ate_percent']:.2f} % of {result['path_length_m']:.1f} m" if result["ate_percent"] is not None else "no path"
    return plot_trajectories(
        gt.positions_xyz, est.positions_xyz, path,
        title=f"{Path(result['trajectory']).name} vs {Path(result['groundtruth']).name}",
        subtitle=f"ATE RMSE {result['ate_rmse_m']:.3f} m ({pct}), {result['matched_poses']} poses, scale {result['scale']:.3f}",
    )
