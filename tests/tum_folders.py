"""TUM folders made from another one for a test: some of its frames, and a covered lens."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np

COVERED = "covered"  # a black frame (the lens covered) with the timestamp of the frame before the next listed one


def tum_subset(seq: Path, out: Path, frames: list) -> Path:
    """A TUM folder of the frames `frames` of `seq` (indices into its rgb.txt; the same images,
    timestamps and ground truth, the images linked, not copied); a COVERED entry is a black image
    with the timestamp of the rendered frame before the next entry (which must be an index)."""
    import cv2

    out.mkdir()
    lines = [ln for ln in (seq / "rgb.txt").read_text().splitlines() if ln and not ln.startswith("#")]
    rows = []
    for n, i in enumerate(frames):
        if i == COVERED:
            before = lines[frames[n + 1] - 1]
            shape = cv2.imread(str(seq / before.split()[1]), cv2.IMREAD_UNCHANGED).shape
            cv2.imwrite(str(out / "covered.png"), np.zeros(shape, np.uint8))
            rows.append(f"{before.split()[0]} covered.png")
        else:
            rows.append(lines[i])
    (out / "rgb.txt").write_text("# timestamp filename\n" + "\n".join(rows) + "\n")
    os.symlink((seq / "rgb").resolve(), out / "rgb")
    for name in ("groundtruth.txt", "settings.yaml"):
        shutil.copy(seq / name, out / name)
    return out
