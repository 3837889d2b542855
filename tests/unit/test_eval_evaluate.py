"""Evaluation: a perturbed copy of a ground truth gives the known ATE, whatever its similarity transform."""

import argparse
import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hetslam.eval import EvaluationError, evaluate
from hetslam.eval.cli import add_commands
from hetslam.io.trajectory import read_trajectory, write_trajectory
from hetslam.sim import scenario_poses



def perturbed(T_gt, offset, scale=0.37, seed=1):
    """A similarity transform of T_gt with positions moved by +-offset along a fixed axis (alternating,
    so zero mean): after Sim(3) alignment the ATE RMSE is that offset."""
    n = len(T_gt)
    S = np.eye(4)
    S[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    S[:3, 3] = [4.0, -2.0, 7.0]
    est = T_gt.copy()
    signs = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
    est[:, :3, 3] += signs[:, None] * offset * np.array([0.0, 1.0, 0.0])
    est = S @ est
    est[:, :3, 3] *= scale
    return est


def path_length(T):
    return float(np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1).sum())


def test_known_ate_after_sim3_alignment(tmp_path):
    T_gt = scenario_poses("nonplanar")
    stamps = np.arange(len(T_gt)) / 30.0
    gt = write_trajectory(tmp_path / "gt.txt", stamps, T_gt, "tum")
    est = write_trajectory(tmp_path / "est.txt", stamps + 0.002, perturbed(T_gt, 0.02, scale=0.37), "tum")
    r = evaluate(est, gt)
    assert r["matched_poses"] == len(T_gt) and r["association"] == "timestamps"
    assert r["ate_rmse_m"] == pytest.approx(0.02, rel=0.03)
    assert r["scale"] == pytest.approx(1 / 0.37, rel=0.01)
    assert r["path_length_m"] == pytest.approx(path_length(T_gt), rel=1e-9)
    assert r["ate_percent"] == pytest.approx(r["ate_rmse_m"] / r["path_length_m"] * 100)
    assert r["rpe_trans_rmse"] == pytest.approx(0.04, rel=0.05)  # consecutive offsets differ by 2 x 2 cm
    exact = evaluate(write_trajectory(tmp_path / "exact.txt", stamps, perturbed(T_gt, 0.0), "tum"), gt)
    assert exact["ate_rmse_m"] < 1e-6


@pytest.mark.parametrize("fmt", ["tum", "kitti"])
def test_perturbed_kitti_groundtruth(kitti07, tmp_path, fmt):
    stamps, T_gt = read_trajectory(kitti07 / "groundtruth.txt")
    est = write_trajectory(tmp_path / f"est.{fmt}", stamps, perturbed(T_gt, 0.5, scale=2.0), fmt)
    for gt_file in ("groundtruth.txt", "groundtruth_kitti_format.txt"):
        r = evaluate(est, kitti07 / gt_file)
        assert r["matched_poses"] == 160
        assert r["association"] == ("timestamps" if fmt == "tum" and gt_file == "groundtruth.txt" else "index")
        assert r["ate_rmse_m"] == pytest.approx(0.5, rel=0.03)
        assert r["path_length_m"] == pytest.approx(90.6, abs=0.2)
        assert r["ate_percent"] == pytest.approx(0.5 / r["path_length_m"] * 100, rel=0.03)


def test_errors_name_the_problem(tmp_path):
    T = scenario_poses("nonplanar", 50)
    stamps = np.arange(50) / 30.0
    gt = write_trajectory(tmp_path / "gt.txt", stamps, T, "tum")
    with pytest.raises(EvaluationError, match="missing.txt: trajectory file not found"):
        evaluate(tmp_path / "missing.txt", gt)
    with pytest.raises(EvaluationError, match="nogt.txt: ground-truth file not found"):
        evaluate(gt, tmp_path / "nogt.txt")
    few = write_trajectory(tmp_path / "few.txt", stamps[:2], T[:2], "tum")
    with pytest.raises(EvaluationError, match="only 2 poses matched \\(by timestamps, max time difference 0.01 s\\), need at least 3"):
        evaluate(few, gt)
    late = write_trajectory(tmp_path / "late.txt", stamps + 100.0, T, "tum")
    with pytest.raises(EvaluationError, match="no poses matched by timestamp"):
        evaluate(late, gt)
    still = write_trajectory(tmp_path / "still.txt", stamps, np.repeat(T[:1], 50, axis=0), "tum")
    with pytest.raises(EvaluationError, match="alignment failed"):
        evaluate(gt, still)


def run_cli(argv):
    parser = argparse.ArgumentParser()
    add_commands(parser.add_subparsers())
    args = parser.parse_args(argv)
    return args.func(args)


def test_cli_json_and_plot(tmp_path, capsys):
    T = scenario_poses("loop")
    stamps = np.arange(len(T)) / 30.0
    gt = write_trajectory(tmp_path / "gt.txt", stamps, T, "tum")
    est = write_trajectory(tmp_path / "trajectory.tum", stamps, perturbed(T, 0.01), "tum")
    assert run_cli(["eval", str(est), str(gt), "--json", "--plot", str(tmp_path / "p.png")]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("ate_rmse_m", "path_length_m", "ate_percent", "rpe_trans_rmse", "matched_poses"):
        assert key in out
    assert out["ate_rmse_m"] == pytest.approx(0.01, rel=0.05)
    assert (tmp_path / "p.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert run_cli(["eval", str(est), str(gt)]) == 0
    text = capsys.readouterr().out
    assert "ATE RMSE" in text and (tmp_path / "trajectory_eval.png").is_file()
