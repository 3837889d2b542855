"""Dataset layouts: each one detected from tiny sequences made here; bad input gives one clear error."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from hetslam.errors import DatasetError, FrameError
from hetslam.io.datasets import open_dataset
from hetslam.io.trajectory import read_trajectory, write_trajectory


def image(i, w=64, h=48):
    rng = np.random.default_rng(i)
    return rng.integers(0, 256, (h, w, 3), dtype=np.uint8)  # colour: readers must return gray


def write_images(folder: Path, names, w=64, h=48):
    folder.mkdir(parents=True, exist_ok=True)
    for i, n in enumerate(names):
        assert cv2.imwrite(str(folder / n), image(i, w, h))


def poses(n):
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, 2, 3] = np.arange(n) * 0.5
    return T


def test_tum_layout_with_groundtruth(tmp_path):
    write_images(tmp_path / "rgb", ["a.png", "b.png", "c.png"])
    (tmp_path / "rgb.txt").write_text("# color images\n# timestamp filename\n1.0 rgb/a.png\n1.5 rgb/b.png\n2.0 rgb/c.png\n")
    write_trajectory(tmp_path / "groundtruth.txt", [1.0, 1.5, 2.0], poses(3), "tum")
    ds = open_dataset(tmp_path)
    assert ds.layout == "tum" and len(ds) == 3 and ds.groundtruth_format == "tum"
    assert ds.groundtruth_path == tmp_path / "groundtruth.txt" and ds.image_size == (64, 48)
    frames = list(ds)
    assert [f.index for f in frames] == [0, 1, 2] and [f.timestamp for f in frames] == [1.0, 1.5, 2.0]
    f = frames[1]
    assert f.image.shape == (48, 64) and f.image.dtype == np.uint8 and f.path == tmp_path / "rgb" / "b.png"
    np.testing.assert_array_equal(f.image, cv2.cvtColor(image(1), cv2.COLOR_BGR2GRAY))
    assert open_dataset(tmp_path / "rgb.txt").layout == "tum"


def test_kitti_official_layout_finds_poses_beside_sequences(tmp_path):
    seq = tmp_path / "dataset" / "sequences" / "07"
    write_images(seq / "image_0", [f"{i:06d}.png" for i in range(4)])
    (seq / "times.txt").write_text("".join(f"{i * 0.1:.6e}\n" for i in range(4)))
    (tmp_path / "dataset" / "poses").mkdir()
    write_trajectory(tmp_path / "dataset" / "poses" / "07.txt", range(4), poses(4), "kitti")
    ds = open_dataset(seq)
    assert ds.layout == "kitti" and len(ds) == 4 and ds.groundtruth_format == "kitti"
    assert ds.groundtruth_path == tmp_path / "dataset" / "poses" / "07.txt"
    assert ds[3].timestamp == pytest.approx(0.3) and ds[3].path.name == "000003.png"


def test_kitti_poses_inside_and_count_mismatch(tmp_path):
    write_images(tmp_path / "image_0", ["000000.png", "000001.png"])
    (tmp_path / "times.txt").write_text("0.0\n0.1\n")
    write_trajectory(tmp_path / "poses.txt", range(2), poses(2), "kitti")
    assert open_dataset(tmp_path).groundtruth_path == tmp_path / "poses.txt"
    (tmp_path / "times.txt").write_text("0.0\n")
    with pytest.raises(DatasetError, match="times.txt: 1 timestamps for 2 images in image_0/"):
        open_dataset(tmp_path)
    (tmp_path / "times.txt").unlink()
    with pytest.raises(DatasetError, match="KITTI layout \\(image_0/\\) without times.txt"):
        open_dataset(tmp_path)


@pytest.mark.parametrize("root_is_mav0", [False, True])
def test_euroc_layout(tmp_path, root_is_mav0):
    mav = tmp_path / "MH_01" / "mav0"
    names = ["1403636579763555584.png", "1403636579813555456.png"]
    write_images(mav / "cam0" / "data", names)
    (mav / "cam0" / "data.csv").write_text("#timestamp [ns],filename\n" + "".join(f"{n[:-4]},{n}\n" for n in names))
    (mav / "state_groundtruth_estimate0").mkdir()
    write_trajectory(mav / "state_groundtruth_estimate0" / "data.csv", [1403636579.76, 1403636579.81], poses(2), "euroc")
    ds = open_dataset(mav if root_is_mav0 else tmp_path / "MH_01")
    assert ds.layout == "euroc" and len(ds) == 2 and ds.groundtruth_format == "euroc"
    assert ds[1].timestamp == pytest.approx(1403636579.813555456)
    assert read_trajectory(ds.groundtruth_path)[1].shape == (2, 4, 4)


def test_image_folder_natural_order_and_fps(tmp_path):
    write_images(tmp_path, ["img10.jpg", "img2.jpg", "img1.jpg"])
    ds = open_dataset(tmp_path, fps=20)
    assert ds.layout == "folder" and ds.groundtruth_path is None
    assert [p.name for p in ds.paths] == ["img1.jpg", "img2.jpg", "img10.jpg"]
    assert [f.timestamp for f in ds] == [0.0, 0.05, 0.1]


def test_video_file(tmp_path):
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 15.0, (64, 48))
    assert writer.isOpened()
    for i in range(5):
        writer.write(np.full((48, 64, 3), 40 * i, np.uint8))
    writer.release()
    ds = open_dataset(path)
    assert ds.layout == "video" and len(ds) == 5 and ds.image_size == (64, 48)
    frames = list(ds)
    assert [f.timestamp for f in frames] == pytest.approx([i / 15 for i in range(5)])
    assert [int(np.median(f.image)) for f in frames] == pytest.approx([0, 40, 80, 120, 160], abs=3)
    assert ds[2].image.shape == (48, 64)  # random access by seeking


def test_bad_frames_raise_frame_error_and_iteration_goes_on(tmp_path):
    write_images(tmp_path / "rgb", ["0.png", "2.png", "4.png"])
    (tmp_path / "rgb" / "1.png").write_bytes(b"not a png at all")
    cv2.imwrite(str(tmp_path / "rgb" / "4.png"), image(4, 32, 32))  # wrong size
    (tmp_path / "rgb.txt").write_text("".join(f"{i} rgb/{i}.png\n" for i in range(5)))
    ds = open_dataset(tmp_path)
    it = iter(ds)
    assert next(it).index == 0
    with pytest.raises(FrameError, match=r"1.png: cannot decode image \(corrupt or not an image\)"):
        next(it)
    assert next(it).index == 2
    with pytest.raises(FrameError, match=r"3.png: image file missing"):
        next(it)
    with pytest.raises(FrameError, match=r"4.png: image is 32x32, the sequence's is 64x48"):
        next(it)
    errors = []
    assert [f.index for f in ds.frames(skip_errors=True, on_error=errors.append)] == [0, 2]
    assert len(errors) == 3


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda p: p, "empty folder"),
        (lambda p: (p / "notes.txt").write_text("hi"), "unknown dataset layout"),
        (lambda p: (p / "rgb.txt").write_text("# nothing\n"), "rgb.txt: lists no images"),
        (lambda p: (p / "rgb.txt").write_text("abc rgb/0.png\n"), "rgb.txt: line 1: timestamp 'abc' is not a number"),
    ],
)
def test_bad_folders(tmp_path, make, message):
    make(tmp_path)
    with pytest.raises(DatasetError, match=message):
        open_dataset(tmp_path)


def test_unreadable_video_and_missing_path(tmp_path):
    bad = tmp_path / "broken.mp4"
    bad.write_bytes(b"\x00" * 1000)
    with pytest.raises(DatasetError, match="broken.mp4: cannot open as a video"):
        open_dataset(bad)
    with pytest.raises(DatasetError, match="no such file or folder"):
        open_dataset(tmp_path / "missing")


def test_shared_kitti_subset_opens_as_tum_with_groundtruth(kitti07):
    ds = open_dataset(kitti07)
    assert ds.layout == "tum" and len(ds) == 160 and ds.image_size == (1226, 370)
    assert ds.groundtruth_format == "tum"
    stamps, T = read_trajectory(ds.groundtruth_path)
    assert len(stamps) == 160 and stamps[1] == pytest.approx(ds[1].timestamp)
