"""Image sequences: TUM RGB-D, KITTI odometry, EuRoC MAV, a plain folder of images, a video file.

open_dataset() detects the layout from the files present. Images are read lazily, as 8-bit gray; a
frame that cannot be read raises FrameError naming its file, and iteration can go on past it
(the caller decides whether to skip the frame or stop the run).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

import cv2
import numpy as np

from hetslam.errors import DatasetError, FrameError
from hetslam.io.image_limits import DEFAULT_LIMITS, ImageHeaderError, ImageLimits, ImageTooLargeError, check_byte_size, check_encoded_image

IMAGE_EXTENSIONS = {".png", ".jpg", ".jpeg", ".bmp", ".pgm", ".ppm", ".tif", ".tiff", ".webp"}
VIDEO_EXTENSIONS = {".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg", ".wmv", ".flv"}
DEFAULT_FPS = 30.0


@dataclass(frozen=True)
class Frame:
    index: int
    timestamp: float  # seconds
    image: np.ndarray  # (H, W) uint8 gray
    path: Path  # the image file, or the video file for a frame of a video


def _natural_key(name: str):
    return [int(tok) if tok.isdigit() else tok.lower() for tok in re.split(r"(\d+)", name)]


def _to_gray(image: np.ndarray) -> np.ndarray:
    if image.ndim == 3:
        code = cv2.COLOR_BGRA2GRAY if image.shape[2] == 4 else cv2.COLOR_BGR2GRAY
        image = cv2.cvtColor(image, code)
    if image.dtype != np.uint8:  # e.g. a 16-bit PNG: scale to 8 bits like a viewer would
        image = cv2.normalize(image, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    return np.ascontiguousarray(image)


def read_gray(path: Path, limits: ImageLimits = DEFAULT_LIMITS) -> np.ndarray:
    """One image file as (H, W) uint8 gray, or FrameError naming the file and the problem. A file
    over limits.max_bytes, or whose header says more than limits.max_pixels, is refused before it is
    read whole or decoded (hetslam.io.image_limits)."""
    if not path.exists():
        raise FrameError(f"{path}: image file missing")
    if not path.is_file():
        raise FrameError(f"{path}: not a file")
    try:
        check_byte_size(path.stat().st_size, limits, str(path))
        data = path.read_bytes()
        check_encoded_image(data, limits, str(path))
    except (ImageTooLargeError, ImageHeaderError, OSError) as exc:
        raise FrameError(str(exc)) from None
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None or image.size == 0:
        raise FrameError(f"{path}: cannot decode image (corrupt or not an image)")
    return _to_gray(image)


class Dataset:
    """A sequence of frames. len(), iteration (resumable after a FrameError), dataset[i]."""

    layout: str = ""

    def __init__(self, root: Path, stamps: np.ndarray, groundtruth_path: Path | None = None,
                 groundtruth_format: str | None = None):
        self.root = Path(root)
        self.timestamps = np.asarray(stamps, dtype=np.float64)
        self.groundtruth_path = groundtruth_path
        self.groundtruth_format = groundtruth_format if groundtruth_path is not None else None
        self._size: tuple[int, int] | None = None

    def __len__(self) -> int:
        return len(self.timestamps)

    def __repr__(self) -> str:
        gt = f", groundtruth={self.groundtruth_path} ({self.groundtruth_format})" if self.groundtruth_path else ""
        return f"<{type(self).__name__} {self.layout} {self.root} frames={len(self)}{gt}>"

    def __getitem__(self, index: int) -> Frame:
        if not -len(self) <= index < len(self):
            raise IndexError(f"frame {index} out of range (dataset has {len(self)} frames)")
        index %= len(self)
        return self._checked(index, *self._load(index))

    def __iter__(self) -> Iterator[Frame]:
        return _FrameIterator(self)

    def frames(self, skip_errors: bool = False, on_error: Callable[[FrameError], None] | None = None) -> Iterator[Frame]:
        """Iterate; with skip_errors a bad frame is reported to on_error and skipped instead of raised."""
        it = iter(self)
        while True:
            try:
                yield next(it)
            except StopIteration:
                return
            except FrameError as exc:
                if not skip_errors:
                    raise
                if on_error is not None:
                    on_error(exc)

    @property
    def image_size(self) -> tuple[int, int]:
        """(width, height), from the first readable frame."""
        if self._size is None:
            for i in range(len(self)):
                try:
                    image, _ = self._load(i)
                except FrameError:
                    continue
                self._size = (image.shape[1], image.shape[0])
                break
            else:
                raise DatasetError(f"{self.root}: no readable frame to take the image size from")
        return self._size

    def _checked(self, index: int, image: np.ndarray, path: Path) -> Frame:
        size = (image.shape[1], image.shape[0])
        if self._size is None:
            self._size = size
        elif size != self._size:
            raise FrameError(f"{path}: image is {size[0]}x{size[1]}, the sequence's is {self._size[0]}x{self._size[1]}")
        return Frame(index, float(self.timestamps[index]), image, path)

    def _load(self, index: int) -> tuple[np.ndarray, Path]:
        raise NotImplementedError


class _FrameIterator:
    """Advances before loading, so after a FrameError the next call returns the next frame."""

    def __init__(self, dataset: Dataset):
        self.dataset = dataset
        self.next_index = 0

    def __iter__(self):
        return self

    def __next__(self) -> Frame:
        if self.next_index >= len(self.dataset):
            raise StopIteration
        i = self.next_index
        self.next_index += 1
        return self.dataset[i]


class ImageListDataset(Dataset):
    def __init__(self, layout: str, root: Path, stamps, paths: list[Path], groundtruth_path=None, groundtruth_format=None):
        super().__init__(root, stamps, groundtruth_path, groundtruth_format)
        self.layout = layout
        self.paths = list(paths)

    def _load(self, index: int) -> tuple[np.ndarray, Path]:
        path = self.paths[index]
        return read_gray(path), path


class VideoDataset(Dataset):
    layout = "video"

    def __init__(self, path: Path, fps: float | None = None):
        self._cap: cv2.VideoCapture | None = None
        cap = cv2.VideoCapture(str(path))
        try:
            if not cap.isOpened():
                raise DatasetError(f"{path}: cannot open as a video (OpenCV VideoCapture failed)")
            ok, first = cap.read()
            if not ok or first is None:
                raise DatasetError(f"{path}: video has no readable frame")
            count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
            native_fps = cap.get(cv2.CAP_PROP_FPS)
            if count <= 0:  # some containers do not store it: count by decoding
                count = 1
                while cap.grab():
                    count += 1
        finally:
            cap.release()
        self.fps = float(fps or (native_fps if native_fps and native_fps > 0 else DEFAULT_FPS))
        super().__init__(path, np.arange(count) / self.fps)
        self._size = (first.shape[1], first.shape[0])
        self._pos = 0  # index of the frame the open capture reads next

    def _load(self, index: int) -> tuple[np.ndarray, Path]:
        if self._cap is None or index != self._pos:
            if self._cap is None:
                self._cap = cv2.VideoCapture(str(self.root))
            if index != 0 or self._pos != 0:
                self._cap.set(cv2.CAP_PROP_POS_FRAMES, index)  # seeking: slow, only for random access
        self._pos = index + 1
        ok, image = self._cap.read()
        if not ok or image is None:
            raise FrameError(f"{self.root}: frame {index}: cannot decode video frame")
        return _to_gray(image), self.root

    def close(self) -> None:
        if getattr(self, "_cap", None) is not None:
            self._cap.release()
            self._cap = None

    def __del__(self):
        self.close()


# ---- layout readers --------------------------------------------------------------------------


def _read_table(path: Path, sep: str | None) -> list[tuple[int, list[str]]]:
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{path}: cannot read ({exc})") from None
    rows = []
    for n, line in enumerate(text.splitlines()):
        line = line.strip()
        if line and not line.startswith("#"):
            rows.append((n + 1, [p.strip() for p in line.split(sep)]))
    return rows


def _open_tum(root: Path) -> Dataset:
    listing = root / "rgb.txt"
    stamps, paths = [], []
    for lineno, parts in _read_table(listing, None):
        if len(parts) < 2:
            raise DatasetError(f"{listing}: line {lineno}: expected 'timestamp filename'")
        try:
            stamps.append(float(parts[0]))
        except ValueError:
            raise DatasetError(f"{listing}: line {lineno}: timestamp '{parts[0]}' is not a number") from None
        paths.append(root / parts[1])
    if not paths:
        raise DatasetError(f"{listing}: lists no images")
    gt = root / "groundtruth.txt"
    return ImageListDataset("tum", root, stamps, paths, gt if gt.is_file() else None, "tum")


def _euroc_root(path: Path) -> Path | None:
    for mav in (path / "mav0", path):
        if (mav / "cam0" / "data.csv").is_file():
            return mav
    return None


def _open_euroc(mav: Path) -> Dataset:
    listing = mav / "cam0" / "data.csv"
    stamps, paths = [], []
    for lineno, parts in _read_table(listing, ","):
        if len(parts) < 2:
            raise DatasetError(f"{listing}: line {lineno}: expected 'timestamp [ns],filename'")
        try:
            stamps.append(int(parts[0]) * 1e-9)
        except ValueError:
            raise DatasetError(f"{listing}: line {lineno}: timestamp '{parts[0]}' is not an integer (ns)") from None
        paths.append(mav / "cam0" / "data" / parts[1])
    if not paths:
        raise DatasetError(f"{listing}: lists no images")
    gt = mav / "state_groundtruth_estimate0" / "data.csv"
    return ImageListDataset("euroc", mav, stamps, paths, gt if gt.is_file() else None, "euroc")


def _kitti_images(root: Path) -> Path | None:
    for name in ("image_0", "image_2"):  # left gray, else left colour
        if (root / name).is_dir():
            return root / name
    return None


def _kitti_groundtruth(root: Path) -> Path | None:
    # dataset/sequences/07 with dataset/poses/07.txt (the official layout), poses/ beside the
    # sequence folder, poses.txt or NN.txt inside it.
    name = root.name
    for p in (root.parent.parent / "poses" / f"{name}.txt", root.parent / "poses" / f"{name}.txt",
              root / "poses" / f"{name}.txt", root / "poses.txt", root / f"{name}.txt"):
        if p.is_file():
            return p
    return None


def _image_files(folder: Path) -> list[Path]:
    files = [p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_EXTENSIONS]
    return sorted(files, key=lambda p: _natural_key(p.name))


def _open_kitti(root: Path, images: Path) -> Dataset:
    times = root / "times.txt"
    stamps = []
    for lineno, parts in _read_table(times, None):
        try:
            stamps.append(float(parts[0]))
        except ValueError:
            raise DatasetError(f"{times}: line {lineno}: '{parts[0]}' is not a number") from None
    paths = _image_files(images)
    if not paths:
        raise DatasetError(f"{images}: no images")
    if len(stamps) != len(paths):
        raise DatasetError(f"{times}: {len(stamps)} timestamps for {len(paths)} images in {images.name}/")
    return ImageListDataset("kitti", root, stamps, paths, _kitti_groundtruth(root), "kitti")


def _open_folder(root: Path, fps: float | None) -> Dataset:
    paths = _image_files(root)
    fps = float(fps or DEFAULT_FPS)
    return ImageListDataset("folder", root, np.arange(len(paths)) / fps, paths)


def open_dataset(path: str | os.PathLike, fps: float | None = None, topic: str | None = None,
                 camera_info_topic: str | None = None) -> Dataset:
    """Detect the layout of `path` and open it. fps sets the frame rate of image folders (default 30).
    A ROS bag (.bag, .mcap, .db3, a rosbag2 folder) needs its image topic (hetslam.ros.bag_dataset)."""
    path = Path(path)
    if not path.exists():
        raise DatasetError(f"{path}: no such file or folder")
    from hetslam.ros.bag_dataset import is_bag  # rosbags itself only once a bag is opened

    if is_bag(path):
        from hetslam.ros.bag_dataset import open_bag

        return open_bag(path, topic, camera_info_topic)
    if topic is not None:
        raise DatasetError(f"{path}: --topic {topic} applies to ROS bags (.bag, .mcap, .db3, a rosbag2 folder)")
    if path.is_file():
        if path.name == "rgb.txt":
            return _open_tum(path.parent)
        if path.suffix.lower() in IMAGE_EXTENSIONS:
            raise DatasetError(f"{path}: is a single image; pass the folder that holds the sequence")
        return VideoDataset(path, fps)
    if (path / "rgb.txt").is_file():
        return _open_tum(path)
    mav = _euroc_root(path)
    if mav is not None:
        return _open_euroc(mav)
    images = _kitti_images(path)
    if images is not None:
        if not (path / "times.txt").is_file():
            raise DatasetError(f"{path}: KITTI layout ({images.name}/) without times.txt")
        return _open_kitti(path, images)
    try:
        entries = list(path.iterdir())
    except OSError as exc:
        raise DatasetError(f"{path}: cannot list folder ({exc.strerror})") from None
    if not entries:
        raise DatasetError(f"{path}: empty folder")
    if any(p.is_file() and p.suffix.lower() in IMAGE_EXTENSIONS for p in entries):
        return _open_folder(path, fps)
    raise DatasetError(
        f"{path}: unknown dataset layout (expected rgb.txt (TUM), mav0/cam0/data.csv (EuRoC), "
        "image_0/ + times.txt (KITTI), image files, or a video file)"
    )
