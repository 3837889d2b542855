"""Keypoints of one image as parallel arrays (the contract in docs/architecture.md)."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from hetslam.features.errors import FeatureError

DESCRIPTOR_BYTES = 32  # 256-bit rBRIEF


@dataclass(frozen=True, eq=False)
class Keypoints:
    """ORB keypoints of one image.

    uv (N,2) float64 level-0 pixels as detected; octave (N,) int pyramid level; angle (N,) degrees in
    [0,360); response (N,) FAST score; size (N,) patch diameter at level 0 (ORB-SLAM2: PATCH_SIZE *
    scale of the level); desc (N,32) uint8; uvu (N,2) undistorted pixels or None until set with
    `with_undistorted`.
    """

    uv: np.ndarray
    octave: np.ndarray
    angle: np.ndarray
    response: np.ndarray
    size: np.ndarray
    desc: np.ndarray
    uvu: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = len(self.uv)
        if self.uv.ndim != 2 or self.uv.shape[1] != 2:
            raise FeatureError(f"Keypoints.uv must be (N,2), got {self.uv.shape}")
        for name in ("octave", "angle", "response", "size"):
            a = getattr(self, name)
            if a.shape != (n,):
                raise FeatureError(f"Keypoints.{name} must be ({n},), got {a.shape}")
        if self.desc.shape != (n, DESCRIPTOR_BYTES) or self.desc.dtype != np.uint8:
            raise FeatureError(f"Keypoints.desc must be ({n},{DESCRIPTOR_BYTES}) uint8, got {self.desc.shape} {self.desc.dtype}")
        if self.uvu is not None and self.uvu.shape != (n, 2):
            raise FeatureError(f"Keypoints.uvu must be ({n},2), got {self.uvu.shape}")

    def __len__(self) -> int:
        return len(self.uv)

    @property
    def points(self) -> np.ndarray:
        """Undistorted pixels where set, else the detected ones (what matchers compare positions with)."""
        return self.uv if self.uvu is None else self.uvu

    def subset(self, idx: np.ndarray) -> Keypoints:
        """Keypoints at `idx` (an index array or a boolean mask), all fields kept parallel."""
        idx = np.asarray(idx)
        return Keypoints(
            uv=self.uv[idx], octave=self.octave[idx], angle=self.angle[idx], response=self.response[idx],
            size=self.size[idx], desc=self.desc[idx], uvu=None if self.uvu is None else self.uvu[idx],
        )

    def with_undistorted(self, camera) -> Keypoints:
        """A copy with uvu = camera.undistort(uv)."""
        return replace(self, uvu=undistort_keypoints(self.uv, camera))

    @staticmethod
    def empty() -> Keypoints:
        return Keypoints(
            uv=np.zeros((0, 2)), octave=np.zeros(0, np.int32), angle=np.zeros(0), response=np.zeros(0),
            size=np.zeros(0), desc=np.zeros((0, DESCRIPTOR_BYTES), np.uint8), uvu=np.zeros((0, 2)),
        )


def undistort_keypoints(uv: np.ndarray, camera) -> np.ndarray:
    """Detected pixels (N,2) -> undistorted pixels (N,2) with the camera's radial-tangential model
    (ORB-SLAM2 Frame::UndistortKeyPoints; a copy when the camera has no distortion)."""
    uv = np.asarray(uv, dtype=np.float64)
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise FeatureError(f"undistort_keypoints: uv must be (N,2), got {uv.shape}")
    return camera.undistort(uv)
