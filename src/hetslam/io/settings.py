"""ORB-SLAM2 camera settings files (OpenCV FileStorage YAML, `%YAML:1.0`), read unchanged and validated.

ORB-SLAM2 reads these with cv::FileStorage (System.cc, Tracking.cc); PyYAML cannot parse them (the
`%YAML:1.0` directive is not YAML 1.1), so cv2.FileStorage reads them here as well. Every field is
checked on its own and the first problem is reported as `<file>: <key>: <problem>`.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Callable, Mapping

import cv2

from hetslam.camera.pinhole import PinholeCamera
from hetslam.errors import SettingsError

# Where bare settings names ("KITTI04-12") are looked up: an explicit folder, then the files shipped
# as package data (hetslam/settings/*.yaml, in a checkout and in an installed wheel alike).
SETTINGS_DIR_ENV = "HETSLAM_SETTINGS_DIR"


def shipped_settings_dir() -> Path:
    """The folder of the shipped settings files (package data beside the modules, as the vocabulary).
    cv2.FileStorage reads file paths, which an installed wheel (unzipped) has."""
    return Path(str(resources.files("hetslam") / "settings"))


@dataclass(frozen=True)
class OrbSettings:
    """ORBextractor.* of an ORB-SLAM2 settings file."""

    n_features: int = 1000
    scale_factor: float = 1.2
    n_levels: int = 8
    ini_th_fast: int = 20
    min_th_fast: int = 7


@dataclass(frozen=True)
class Settings:
    camera: PinholeCamera
    orb: OrbSettings
    path: Path | None = None

    def with_image_size(self, width: int, height: int) -> "Settings":
        """A copy whose camera has the given image size (ORB-SLAM2's files do not carry it)."""
        if int(width) <= 0 or int(height) <= 0:
            raise SettingsError(f"{self.path or 'settings'}: image size must be positive, got {width}x{height}")
        # _cache is passed explicitly: dataclasses.replace would otherwise share the old camera's
        # cached image bounds, which depend on the size.
        camera = dataclasses.replace(self.camera, width=int(width), height=int(height), _cache={})
        return dataclasses.replace(self, camera=camera)


@dataclass(frozen=True)
class _Field:
    key: str
    kind: str  # "real" | "int" | "flag"
    required: bool = True
    default: float | int | None = None
    check: Callable[[float], bool] | None = None
    rule: str = ""


_FIELDS = [
    _Field("Camera.fx", "real", check=lambda v: v > 0, rule="must be > 0"),
    _Field("Camera.fy", "real", check=lambda v: v > 0, rule="must be > 0"),
    _Field("Camera.cx", "real", check=lambda v: v >= 0, rule="must be >= 0"),
    _Field("Camera.cy", "real", check=lambda v: v >= 0, rule="must be >= 0"),
    _Field("Camera.k1", "real"),
    _Field("Camera.k2", "real"),
    _Field("Camera.p1", "real"),
    _Field("Camera.p2", "real"),
    _Field("Camera.k3", "real", required=False, default=0.0),
    _Field("Camera.fps", "real", required=False, default=30.0, check=lambda v: v > 0, rule="must be > 0"),
    _Field("Camera.RGB", "flag", required=False, default=1),
    _Field("Camera.width", "int", required=False, default=0, check=lambda v: v > 0, rule="must be > 0"),
    _Field("Camera.height", "int", required=False, default=0, check=lambda v: v > 0, rule="must be > 0"),
    _Field("ORBextractor.nFeatures", "int", check=lambda v: v >= 1, rule="must be >= 1"),
    _Field("ORBextractor.scaleFactor", "real", check=lambda v: v > 1.0, rule="must be > 1"),
    _Field("ORBextractor.nLevels", "int", check=lambda v: 1 <= v <= 32, rule="must be in [1, 32]"),
    _Field("ORBextractor.iniThFAST", "int", check=lambda v: 1 <= v <= 255, rule="must be in [1, 255]"),
    _Field("ORBextractor.minThFAST", "int", check=lambda v: 1 <= v <= 255, rule="must be in [1, 255]"),
]


def _read_header(path: Path) -> None:
    try:
        with open(path, "rb") as fh:
            first = fh.readline().decode("utf-8", "replace").strip()
    except FileNotFoundError:
        raise SettingsError(f"{path}: settings file not found") from None
    except IsADirectoryError:
        raise SettingsError(f"{path}: is a folder, expected an ORB-SLAM2 settings file") from None
    except OSError as exc:
        raise SettingsError(f"{path}: cannot read settings file ({exc.strerror})") from None
    if not (first.startswith("%YAML:1.") or first.startswith("%YAML 1.0")):
        shown = first if len(first) <= 40 else first[:37] + "..."
        raise SettingsError(f"{path}: line 1: expected the OpenCV FileStorage header '%YAML:1.0', got '{shown}'")


class MissingSettingError(SettingsError):
    """A required field is not in the file (`key` names it): a caller with another source for it
    (a ROS bag's CameraInfo) can say where else it looked."""

    def __init__(self, message: str, key: str):
        super().__init__(message)
        self.key = key


def _node_value(path: Path, fs: cv2.FileStorage, spec: _Field, fallback: Mapping[str, float] | None = None,
                fallback_source: str = ""):
    node = fs.getNode(spec.key)
    where = f"{path}: {spec.key}"
    if node.isNone():
        if fallback is not None and spec.key in fallback:
            return _checked_fallback(spec, fallback[spec.key], f"{fallback_source or 'camera'}: {spec.key}")
        if spec.required:
            raise MissingSettingError(f"{where}: missing", spec.key)
        return spec.default
    if node.isString():
        raise SettingsError(f"{where}: expected a number, got '{node.string()}'")
    if not (node.isReal() or node.isInt()):
        raise SettingsError(f"{where}: expected a number, got a {'sequence' if node.isSeq() else 'mapping'}")
    value = node.real()
    if spec.kind in ("int", "flag"):
        if value != int(value):
            raise SettingsError(f"{where}: expected an integer, got {value:g}")
        value = int(value)
        if spec.kind == "flag" and value not in (0, 1):
            raise SettingsError(f"{where}: expected 0 or 1, got {value}")
    if spec.check is not None and not spec.check(value):
        raise SettingsError(f"{where}: {spec.rule}, got {value:g}")
    return value


def _checked_fallback(spec: _Field, value, where: str):
    if spec.kind in ("int", "flag"):
        value = int(value)
    if spec.check is not None and not spec.check(value):
        raise SettingsError(f"{where}: {spec.rule}, got {value:g}")
    return value


def load_settings(path: str | os.PathLike, camera_fallback: Mapping[str, float] | None = None,
                  fallback_source: str = "") -> Settings:
    """Read and validate an ORB-SLAM2 settings file. Raises SettingsError naming the file and field.

    camera_fallback: values for fields the file lacks ({"Camera.fx": ...}, from a ROS bag's
    CameraInfo, which fallback_source names in errors); a field the file has wins."""
    path = Path(path)
    _read_header(path)
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as exc:
        cause = exc.__cause__ or exc
        detail = str(cause).strip().splitlines()[-1] if str(cause).strip() else type(cause).__name__
        raise SettingsError(f"{path}: not a valid OpenCV FileStorage YAML file ({detail})") from None
    if not fs.isOpened():
        raise SettingsError(f"{path}: OpenCV cannot open it as a FileStorage YAML file")
    try:
        v = {spec.key: _node_value(path, fs, spec, camera_fallback, fallback_source) for spec in _FIELDS}
    finally:
        fs.release()
    if v["ORBextractor.minThFAST"] > v["ORBextractor.iniThFAST"]:
        raise SettingsError(
            f"{path}: ORBextractor.minThFAST: must be <= iniThFAST ({v['ORBextractor.iniThFAST']}), "
            f"got {v['ORBextractor.minThFAST']}"
        )
    camera = PinholeCamera(
        fx=v["Camera.fx"],
        fy=v["Camera.fy"],
        cx=v["Camera.cx"],
        cy=v["Camera.cy"],
        width=v["Camera.width"],
        height=v["Camera.height"],
        dist=(v["Camera.k1"], v["Camera.k2"], v["Camera.p1"], v["Camera.p2"], v["Camera.k3"]),
        fps=v["Camera.fps"],
        rgb=bool(v["Camera.RGB"]),
    )
    orb = OrbSettings(
        n_features=v["ORBextractor.nFeatures"],
        scale_factor=v["ORBextractor.scaleFactor"],
        n_levels=v["ORBextractor.nLevels"],
        ini_th_fast=v["ORBextractor.iniThFAST"],
        min_th_fast=v["ORBextractor.minThFAST"],
    )
    return Settings(camera=camera, orb=orb, path=path)


def settings_dirs() -> list[Path]:
    """Folders searched by find_settings, in order."""
    dirs = []
    if os.environ.get(SETTINGS_DIR_ENV):
        dirs.append(Path(os.environ[SETTINGS_DIR_ENV]))
    dirs.append(shipped_settings_dir())
    return dirs


def available_settings() -> list[str]:
    names: set[str] = set()
    for d in settings_dirs():
        if d.is_dir():
            names.update(p.stem for p in d.glob("*.yaml"))
    return sorted(names)


def find_settings(name: str | os.PathLike) -> Path:
    """An existing file path as is, or a bare name ("KITTI04-12", "TUM1.yaml") of a shipped settings file."""
    candidate = Path(name)
    if candidate.is_file():
        return candidate
    if candidate.parent == Path("."):
        stem = candidate.name[:-5] if candidate.name.endswith(".yaml") else candidate.name
        for d in settings_dirs():
            p = d / f"{stem}.yaml"
            if p.is_file():
                return p
    known = available_settings()
    hint = f"; shipped settings: {', '.join(known)}" if known else (
        f"; no shipped settings folder found (looked in {', '.join(str(d) for d in settings_dirs())},"
        f" set {SETTINGS_DIR_ENV})"
    )
    raise SettingsError(f"{name}: no such settings file{hint}")
