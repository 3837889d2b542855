"""The KITTI 07 subset as ROS 2 bags (written here with rosbags' writer: MCAP + Image with a
CameraInfo, sqlite3 + JPEG CompressedImage) runs to the folder's trajectory; --rosbag2 writes a
bag whose poses, read back with rosbags, equal trajectory.tum; a bag the run cannot take gets a
one-line error naming the topic and the field."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("rosbags", reason="rosbags (the 'ros' extra) is not installed")

from hetslam.eval import evaluate  # noqa: E402
from hetslam.io import find_settings, load_settings, open_dataset, read_trajectory  # noqa: E402
from hetslam.ros import messages as rm  # noqa: E402
from hetslam.ros.bag_images import write_image_bag  # noqa: E402

pytestmark = pytest.mark.slow
N = 70  # frames: initialization at ~5, a 60-frame trajectory, ~25 s per run in sync mode
TOPIC = "/kitti/camera/image_raw"
ORB_ONLY = """%YAML:1.0
Camera.fps: 10.0
Camera.RGB: 1
ORBextractor.nFeatures: 2000
ORBextractor.scaleFactor: 1.2
ORBextractor.nLevels: 8
ORBextractor.iniThFAST: 20
ORBextractor.minThFAST: 7
"""


def _hetslam(*args, timeout=600):
    return subprocess.run([sys.executable, "-m", "hetslam.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


def _run_argv(source, out, *extra) -> list[str]:
    # sync: the mapper between frames, so a run repeats and two inputs with the same pixels agree
    return [sys.executable, "-m", "hetslam.cli", *map(str, ("run", source, "--out", out, "--max-frames", N, "--mode", "sync",
                                                            "--no-progress", *extra))]  # fmt: skip


def _kitti_frames(kitti07, n=N):
    ds = open_dataset(kitti07)
    return ((ds[i].timestamp, ds[i].image) for i in range(n))


# MCAP + raw Image with a CameraInfo (the settings file has only the ORB fields); sqlite3 + JPEG
# CompressedImage (image_transport's default) with the shipped KITTI settings and no CameraInfo
CASES = {"mcap-image-camerainfo": ("mcap", "mono8", True), "sqlite3-jpeg": ("sqlite3", "jpeg", False)}


@pytest.fixture(scope="module")
def runs(kitti07, tmp_path_factory):
    """The folder's run and each case's bag run (with --rosbag2), the three `hetslam run` processes at
    once: sync runs are one thread each and repeat frame for frame whatever runs beside them, so the
    2-core machine runs them in about half the time of one after the other. -> {name: (out folder, its case's folder)}."""
    root = tmp_path_factory.mktemp("ros-bags")
    (root / "folder").mkdir()
    argvs = {"folder": _run_argv(kitti07, root / "folder" / "out", "--settings", "KITTI04-12")}
    for case, (storage, kind, with_info) in CASES.items():
        tmp = root / case
        tmp.mkdir()
        camera = load_settings(find_settings("KITTI04-12")).camera if with_info else None
        bag = write_image_bag(_kitti_frames(kitti07), tmp / "bag", topic=TOPIC, kind=kind, storage=storage,
                              camera=camera, jpeg_quality=95)
        if with_info:
            (tmp / "orb_only.yaml").write_text(ORB_ONLY)
            settings = tmp / "orb_only.yaml"
        else:
            settings = "KITTI04-12"
        argvs[case] = _run_argv(bag, tmp / "out", "--topic", TOPIC, "--settings", settings, "--rosbag2", tmp / "run_bag")
    logs = {name: open(root / f"{name}.stderr", "w") for name in argvs}  # a file: no pipe to fill while waiting on another
    procs = {name: subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=logs[name]) for name, argv in argvs.items()}
    for name, p in procs.items():
        p.wait(timeout=600)
        logs[name].close()
    for name, p in procs.items():
        assert p.returncode == 0, (name, (root / f"{name}.stderr").read_text()[-3000:])
    return {"folder": (root / "folder" / "out", root / "folder")} | {case: (root / case / "out", root / case) for case in CASES}


@pytest.fixture(scope="module")
def folder_run(runs):
    return runs["folder"][0]


@pytest.mark.parametrize("case", list(CASES))
def test_bag_runs_to_the_folders_trajectory(runs, folder_run, case):
    _, kind, _ = CASES[case]
    out, case_dir = runs[case]

    result = evaluate(out / "trajectory.tum", folder_run / "trajectory.tum")
    print(f"\n{case}: ATE vs the folder's trajectory {result['ate_rmse_m']:.4f} m ({result['ate_percent']:.3f} % of "
          f"{result['path_length_m']:.1f} m, {result['matched_poses']} poses)")
    assert result["matched_poses"] >= N - 12, result
    assert result["ate_percent"] <= 1.0, result  # the folder's trajectory as the reference
    if kind == "mono8":  # the same pixels: the same run, pose for pose
        _, T_bag = read_trajectory(out / "trajectory.tum")
        _, T_dir = read_trajectory(folder_run / "trajectory.tum")
        assert T_bag.shape == T_dir.shape
        np.testing.assert_allclose(T_bag, T_dir, atol=1e-6)

    # the written rosbag2, read back with rosbags: poses, tf and path equal trajectory.tum
    from rosbags.highlevel import AnyReader

    stamps, T_tum = read_trajectory(out / "trajectory.tum")
    got: dict[str, list] = {}
    with AnyReader([case_dir / "run_bag"]) as reader:
        for conn, t_ns, raw in reader.messages():
            got.setdefault(conn.topic, []).append((t_ns, reader.deserialize(raw, conn.msgtype)))
    run = "bag"
    assert set(got) == {"/tf", f"/hetslam/{run}/pose", f"/hetslam/{run}/path", f"/hetslam/{run}/map_points"}
    poses = got[f"/hetslam/{run}/pose"]
    assert len(poses) == len(stamps)
    np.testing.assert_allclose([rm.stamp_seconds(m.header.stamp) for _, m in poses], stamps, atol=1e-6)
    np.testing.assert_allclose([t * 1e-9 for t, _ in poses], stamps, atol=1e-6)  # log time = stamp
    np.testing.assert_allclose([rm.pose_to_matrix(m.pose) for _, m in poses], T_tum, atol=2e-6)
    assert {m.header.frame_id for _, m in poses} == {"map"}
    tfs = [m.transforms[0] for _, m in got["/tf"]]
    assert {(t.header.frame_id, t.child_frame_id) for t in tfs} == {("map", "camera")}
    np.testing.assert_allclose([rm.transform_to_matrix(t.transform) for t in tfs], T_tum, atol=2e-6)
    ((_, path),) = got[f"/hetslam/{run}/path"]
    np.testing.assert_allclose([rm.pose_to_matrix(p.pose) for p in path.poses], T_tum, atol=2e-6)
    ((_, cloud),) = got[f"/hetslam/{run}/map_points"]
    ply = np.loadtxt(out / "map.ply", skiprows=9, usecols=(0, 1, 2)).reshape(-1, 3)
    np.testing.assert_allclose(rm.cloud_xyz(cloud), ply, rtol=1e-6, atol=1e-6)
    assert len(ply) > 1000


def _one_line_error(proc) -> str:
    assert proc.returncode == 2, proc.stderr[-2000:]
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("hetslam: error:")]
    assert len(lines) == 1, proc.stderr[-2000:]
    return lines[0]


def test_bag_without_camera_info_or_with_an_unknown_encoding_is_one_line(kitti07, tmp_path):
    bag = write_image_bag(_kitti_frames(kitti07, 3), tmp_path / "nocam", topic=TOPIC, camera=None)
    (tmp_path / "orb_only.yaml").write_text(ORB_ONLY)
    line = _one_line_error(_hetslam("run", bag, "--topic", TOPIC, "--settings", tmp_path / "orb_only.yaml",
                                    "--out", tmp_path / "o1", "--no-progress"))
    assert f"topic {TOPIC}: no sensor_msgs/msg/CameraInfo in the bag" in line and "Camera.fx: missing" in line

    from rosbags.rosbag2 import Writer

    from hetslam.ros.extra import typestore

    odd = tmp_path / "yuv"
    with Writer(odd, version=8) as w:
        c = w.add_connection(TOPIC, rm.IMAGE, typestore=typestore())
        for t, img in _kitti_frames(kitti07, 2):
            msg = rm.image_message(t, img)
            msg.encoding = "yuv422"
            w.write(c, int(t * 1e9) + 1, rm.serialize(msg))
    line = _one_line_error(_hetslam("run", odd, "--topic", TOPIC, "--settings", "KITTI04-12", "--out", tmp_path / "o2",
                                    "--no-progress"))
    assert f"topic {TOPIC}: encoding: 'yuv422' is not supported" in line
    line = _one_line_error(_hetslam("run", odd, "--topic", "/missing", "--settings", "KITTI04-12", "--out",
                                    tmp_path / "o3", "--no-progress"))
    assert "topic /missing: not in the bag" in line
