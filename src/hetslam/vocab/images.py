"""ORB descriptors of training images, for `hetslam vocab train` and the default vocabulary."""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Iterable

import cv2
import numpy as np

from hetslam.features import ORBExtractor
from hetslam.vocab.errors import VocabularyError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".pgm", ".ppm", ".tif", ".tiff")


def expand_image_paths(paths: Iterable[str | Path]) -> list[Path]:
    """Files as given, folders as their image files (recursively, sorted)."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            found = sorted(f for f in p.rglob("*") if f.suffix.lower() in IMAGE_SUFFIXES and f.is_file())
            if not found:
                raise VocabularyError(f"{p}: folder holds no images ({', '.join(IMAGE_SUFFIXES)})")
            out += found
        elif p.is_file():
            out.append(p)
        else:
            raise VocabularyError(f"{p}: no such image file or folder")
    return out


def image_descriptors(paths: Iterable[Path], extractor: ORBExtractor,
                      progress: Callable[[int, int], None] | None = None) -> list[np.ndarray]:
    """ORB descriptors (Ni,32) uint8 of each image (read as gray)."""
    paths = list(paths)
    out = []
    for i, p in enumerate(paths):
        img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise VocabularyError(f"{p}: cannot read as an image")
        out.append(extractor.extract(img).desc)
        if progress is not None:
            progress(i + 1, len(paths))
    return out
