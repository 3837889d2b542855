"""Trajectory files: every format round-trips, formats are detected, malformed files give clear errors."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hetslam.io.trajectory import TrajectoryError, TrajectoryWriter, detect_format, read_trajectory, write_trajectory


def random_poses(n, seed=0):
    rng = np.random.default_rng(seed)
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = Rotation.random(n, random_state=seed).as_matrix()
    T[:, :3, 3] = rng.normal(0, 10, (n, 3))
    stamps = 1403636579.763555 + np.cumsum(rng.uniform(0.03, 0.06, n))  # EuRoC-like epoch seconds
    return np.round(stamps, 6), T


@pytest.mark.parametrize("fmt", ["tum", "kitti", "euroc"])
def test_round_trip(tmp_path, fmt):
    stamps, T = random_poses(50)
    p = write_trajectory(tmp_path / f"traj.{fmt}", stamps, T, fmt)
    assert detect_format(p) == fmt
    s2, T2 = read_trajectory(p)
    np.testing.assert_allclose(T2, T, atol=2e-8)
    if fmt == "kitti":
        np.testing.assert_array_equal(s2, np.arange(50))  # KITTI has no stamps: line indices
    else:
        np.testing.assert_allclose(s2, stamps, atol=1e-6)


def test_euroc_stamps_are_integer_nanoseconds(tmp_path):
    stamps, T = random_poses(3)
    p = write_trajectory(tmp_path / "t.csv", stamps, T, "euroc")
    lines = p.read_text().splitlines()
    assert lines[0].startswith("#timestamp [ns]")
    assert lines[1].split(",")[0] == str(int(round(stamps[0] * 1e9)))
    # w-first quaternion, as EuRoC's ground truth
    qw = float(lines[1].split(",")[4])
    assert abs(qw) == pytest.approx(abs(Rotation.from_matrix(T[0, :3, :3]).as_quat()[3]), abs=1e-8)


def test_reads_euroc_groundtruth_with_extra_columns(tmp_path):
    p = tmp_path / "data.csv"
    p.write_text("#timestamp,p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],q_RS_w [],q_RS_x [],q_RS_y [],q_RS_z [],v_x,v_y,v_z\n"
                 "1403636580838555648,4.688,-1.786,0.783,0.5,-0.5,0.5,-0.5,0.1,0.2,0.3\n")
    s, T = read_trajectory(p)
    assert s[0] == pytest.approx(1403636580.838555648)
    np.testing.assert_allclose(T[0, :3, 3], [4.688, -1.786, 0.783])
    np.testing.assert_allclose(T[0, :3, :3], Rotation.from_quat([-0.5, 0.5, -0.5, 0.5]).as_matrix(), atol=1e-12)


def test_tum_comment_and_writer_flushes_each_pose(tmp_path):
    stamps, T = random_poses(4)
    p = write_trajectory(tmp_path / "gt.txt", stamps, T, "tum", comment="ground truth\ntimestamp tx ty tz qx qy qz qw")
    assert p.read_text().startswith("# ground truth\n# timestamp")
    with TrajectoryWriter(tmp_path / "live.tum") as w:
        w.write(stamps[0], T[0])
        w.write(stamps[1], T[1])
        s_mid, _ = read_trajectory(tmp_path / "live.tum")  # readable while the run goes on
        assert len(s_mid) == 2
    with pytest.raises(TrajectoryError, match="only tum"):
        write_trajectory(tmp_path / "k.txt", stamps, T, "kitti", comment="x")


@pytest.mark.parametrize(
    "text, message",
    [
        ("", "no poses"),
        ("# only a comment\n", "no poses"),
        ("1 2 3\n", "line 1: 3 columns, expected 8 \\(TUM\\), 12 \\(KITTI\\)"),
        ("0.0 1 2 3 0 0 0 1\n0.1 1 2 x 0 0 0 1\n", "line 2: not a number"),
        ("0.0 1 2 3 0 0 0 1\n0.1 1 2 3 0 0 0\n", "line 2: 7 columns, expected 8 \\(tum format\\)"),
        ("0.0 1 2 3 0 0 0 0\n", "pose 0: quaternion of zero length"),
    ],
)
def test_malformed_files(tmp_path, text, message):
    p = tmp_path / "bad.txt"
    p.write_text(text)
    with pytest.raises(TrajectoryError, match=message):
        read_trajectory(p)


def test_bad_arguments(tmp_path):
    stamps, T = random_poses(3)
    with pytest.raises(TrajectoryError, match="unknown trajectory format 'xyz'"):
        write_trajectory(tmp_path / "a", stamps, T, "xyz")
    with pytest.raises(TrajectoryError, match="2 timestamps for 3 poses"):
        write_trajectory(tmp_path / "a", stamps[:2], T, "tum")
    with pytest.raises(TrajectoryError, match="shape \\(N,4,4\\)"):
        write_trajectory(tmp_path / "a", stamps, T[:, :3], "tum")
    with pytest.raises(TrajectoryError, match="trajectory file not found"):
        read_trajectory(tmp_path / "missing.txt")
