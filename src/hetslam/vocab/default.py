"""The recipe of the shipped default vocabulary (hetslam/data/orb_vocab.hsv).

It is trained only on images we may ship: the simulator's renders (our own dead-leaves textures),
never on KITTI or other data whose license forbids redistribution. The seeds differ from seed 0,
the one tests and acceptance runs use, so the vocabulary has not seen the sequences it is judged on.
Rebuild with `hetslam vocab train-default --out src/hetslam/data/orb_vocab.hsv`.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Callable

from hetslam.features import ORBExtractor
from hetslam.vocab.images import expand_image_paths, image_descriptors
from hetslam.vocab.training import train_vocabulary
from hetslam.vocab.tree import Vocabulary

DEFAULT_SCENARIOS = ("loop", "nonplanar", "kidnap", "planar")
DEFAULT_SEEDS = (1, 2, 3)
DEFAULT_FRAMES = 40  # per render: a coarse sampling of each path gives varied viewpoints
DEFAULT_K, DEFAULT_LEVELS = 10, 5
DEFAULT_FEATURES = 1000  # the simulator settings' ORBextractor.nFeatures


def train_default_vocabulary(scenarios=DEFAULT_SCENARIOS, seeds=DEFAULT_SEEDS, frames: int = DEFAULT_FRAMES,
                             k: int = DEFAULT_K, levels: int = DEFAULT_LEVELS, n_features: int = DEFAULT_FEATURES,
                             seed: int = 0, progress: Callable[[str], None] | None = None) -> Vocabulary:
    from hetslam.sim import render_scenario

    extractor = ORBExtractor(n_features)
    descs = []
    with tempfile.TemporaryDirectory(prefix="hetslam-vocab-") as tmp:
        for name in scenarios:
            for s in seeds:
                out = render_scenario(name, Path(tmp) / f"{name}-{s}", seed=s, frames=frames)
                descs += image_descriptors(expand_image_paths([out / "rgb"]), extractor)
                if progress is not None:
                    progress(f"rendered and extracted {name} seed {s}: {len(descs)} images")
    if progress is not None:
        progress(f"training on {sum(len(d) for d in descs)} descriptors of {len(descs)} images")
    return train_vocabulary(descs, k=k, levels=levels, seed=seed)
