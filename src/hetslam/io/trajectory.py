"""Trajectory files of camera poses T_wc: TUM, KITTI and EuRoC formats.

- tum:   `timestamp tx ty tz qx qy qz qw` per line, seconds (TUM RGB-D benchmark, ORB-SLAM2's
         SaveTrajectoryTUM / SaveKeyFrameTrajectoryTUM).
- kitti: 12 numbers per line, the top 3x4 of T_wc row-major, no timestamps (KITTI odometry poses/NN.txt,
         ORB-SLAM2's SaveTrajectoryKITTI). Read back, the stamps are the line indices 0, 1, 2, ...
- euroc: CSV `#timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],q_RS_w [],q_RS_x [],q_RS_y [],q_RS_z []`
         with integer nanosecond stamps and w-first quaternions (EuRoC MAV ground truth; extra columns
         such as velocities and biases are ignored when reading).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from hetslam.errors import DatasetError

FORMATS = ("tum", "kitti", "euroc")
EUROC_HEADER = "#timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],q_RS_w [],q_RS_x [],q_RS_y [],q_RS_z []"


class TrajectoryError(DatasetError):
    """A trajectory file is missing, malformed, or has an unknown format."""


def _check_poses(stamps, T_wc) -> tuple[np.ndarray, np.ndarray]:
    T = np.asarray(T_wc, dtype=np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise TrajectoryError(f"poses must have shape (N,4,4), got {T.shape}")
    s = np.asarray(stamps, dtype=np.float64).reshape(-1)
    if len(s) != len(T):
        raise TrajectoryError(f"{len(s)} timestamps for {len(T)} poses")
    if not np.all(np.isfinite(T)):
        raise TrajectoryError("poses contain NaN or infinite values")
    return s, T


def _check_fmt(fmt: str) -> str:
    if fmt not in FORMATS:
        raise TrajectoryError(f"unknown trajectory format '{fmt}', expected one of {', '.join(FORMATS)}")
    return fmt


def format_line(fmt: str, stamp: float, T: np.ndarray) -> str:
    """One pose as one line of the given format (without the newline)."""
    t = T[:3, 3]
    if fmt == "kitti":
        return " ".join(f"{x:.9e}" for x in T[:3, :4].reshape(-1))
    qx, qy, qz, qw = Rotation.from_matrix(T[:3, :3]).as_quat()
    if fmt == "tum":
        return f"{stamp:.6f} {t[0]:.9f} {t[1]:.9f} {t[2]:.9f} {qx:.9f} {qy:.9f} {qz:.9f} {qw:.9f}"
    ns = int(round(stamp * 1e9))
    return f"{ns},{t[0]:.9f},{t[1]:.9f},{t[2]:.9f},{qw:.9f},{qx:.9f},{qy:.9f},{qz:.9f}"


def _header(fmt: str) -> str | None:
    return EUROC_HEADER if fmt == "euroc" else None


def write_trajectory(path: str | os.PathLike, stamps, T_wc, fmt: str = "tum", comment: str | None = None) -> Path:
    """Write poses T_wc (N,4,4) with stamps (N,) in seconds. KITTI drops the stamps, EuRoC writes ns.
    `comment` (TUM only, which allows '#' lines) goes first, each of its lines prefixed with '# '."""
    fmt = _check_fmt(fmt)
    s, T = _check_poses(stamps, T_wc)
    path = Path(path)
    if comment and fmt != "tum":
        raise TrajectoryError(f"{fmt} trajectory files have no comment lines; only tum does")
    head = [f"# {c}" for c in comment.splitlines()] if comment else []
    lines = head + [h for h in [_header(fmt)] if h] + [format_line(fmt, s[i], T[i]) for i in range(len(T))]
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text("".join(line + "\n" for line in lines))
    os.replace(tmp, path)  # never leave a half-written file where a reader expects a trajectory
    return path


class TrajectoryWriter:
    """Append poses one at a time, flushed per line, so a run that stops leaves the trajectory so far."""

    def __init__(self, path: str | os.PathLike, fmt: str = "tum"):
        self.fmt = _check_fmt(fmt)
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = open(self.path, "w")
        self.count = 0
        header = _header(self.fmt)
        if header:
            self._fh.write(header + "\n")
            self._fh.flush()

    def write(self, stamp: float, T_wc: np.ndarray) -> None:
        s, T = _check_poses([stamp], np.asarray(T_wc, dtype=np.float64)[None])
        self._fh.write(format_line(self.fmt, s[0], T[0]) + "\n")
        self._fh.flush()
        self.count += 1

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()

    def __enter__(self) -> "TrajectoryWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _data_lines(path: Path) -> list[tuple[int, str]]:
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise TrajectoryError(f"{path}: trajectory file not found") from None
    except IsADirectoryError:
        raise TrajectoryError(f"{path}: is a folder, expected a trajectory file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise TrajectoryError(f"{path}: cannot read trajectory file ({exc})") from None
    return [(n + 1, line.strip()) for n, line in enumerate(text.splitlines()) if line.strip() and not line.lstrip().startswith("#")]


def detect_format(path: str | os.PathLike) -> str:
    """tum | kitti | euroc from the first data line (commas -> euroc, 12 numbers -> kitti, 8 -> tum)."""
    path = Path(path)
    lines = _data_lines(path)
    if not lines:
        raise TrajectoryError(f"{path}: no poses in trajectory file")
    first = lines[0][1]
    if "," in first:
        return "euroc"
    n = len(first.split())
    if n == 12:
        return "kitti"
    if n == 8:
        return "tum"
    raise TrajectoryError(
        f"{path}: line {lines[0][0]}: {n} columns, expected 8 (TUM), 12 (KITTI) or comma-separated (EuRoC)"
    )


def _parse(path: Path, fmt: str) -> np.ndarray:
    rows = []
    need = {"tum": 8, "kitti": 12, "euroc": 8}[fmt]
    for lineno, line in _data_lines(path):
        parts = line.replace(",", " ").split() if fmt == "euroc" else line.split()
        if len(parts) < need or (fmt != "euroc" and len(parts) != need):
            raise TrajectoryError(f"{path}: line {lineno}: {len(parts)} columns, expected {need} ({fmt} format)")
        try:
            if fmt == "euroc":
                rows.append([int(parts[0]) * 1e-9] + [float(x) for x in parts[1:8]])
            else:
                rows.append([float(x) for x in parts])
        except ValueError:
            raise TrajectoryError(f"{path}: line {lineno}: not a number in '{line[:60]}'") from None
    if not rows:
        raise TrajectoryError(f"{path}: no poses in trajectory file")
    return np.asarray(rows, dtype=np.float64)


def read_trajectory(path: str | os.PathLike, fmt: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(stamps (N,) seconds, T_wc (N,4,4)). fmt=None detects it. KITTI files give stamps 0..N-1."""
    path = Path(path)
    fmt = detect_format(path) if fmt is None else _check_fmt(fmt)
    data = _parse(path, fmt)
    n = len(data)
    T = np.tile(np.eye(4), (n, 1, 1))
    if fmt == "kitti":
        T[:, :3, :4] = data.reshape(n, 3, 4)
        return np.arange(n, dtype=np.float64), T
    stamps, t = data[:, 0], data[:, 1:4]
    q = data[:, 4:8] if fmt == "tum" else data[:, [5, 6, 7, 4]]  # -> x y z w
    norms = np.linalg.norm(q, axis=1)
    bad = np.flatnonzero(~(norms > 1e-6))
    if len(bad):
        raise TrajectoryError(f"{path}: pose {bad[0]}: quaternion of zero length")
    T[:, :3, :3] = Rotation.from_quat(q / norms[:, None]).as_matrix()
    T[:, :3, 3] = t
    return stamps, T
