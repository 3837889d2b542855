"""Where the tracker's ORB extraction runs: the numpy/OpenCV reference in this process, or an
accelerator backend's orb_extract job on this machine's own device (no network hop for a frame).

`--accel auto` (the default) times every backend that serves orb_extract on a probe image of the
camera's size once per process and takes the fastest; a device that fails later falls back to the
reference for the rest of the run, with one logged line.
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass, field

import cv2
import numpy as np

from hetslam.accel import AccelJobError, OrbJob, list_devices, run_job
from hetslam.accel.jobs import validate_orb
from hetslam.features import ORBExtractor
from hetslam.features.keypoints import Keypoints

log = logging.getLogger("hetslam.tracking")

ORB_BACKENDS = ("auto", "numpy", "opencl", "cuda")
POOL = "pool"  # the tracker service only: orb_extract jobs go to the accelerator workers (its run_job)
PROBE_REPEATS = 3  # timed extractions per backend for `auto` (after one warm-up, which also builds kernels)


@dataclass(frozen=True)
class OrbChoice:
    """Which backend extracts ORB features for a run, and why (written to timing.json)."""

    requested: str
    backend: str
    device: str | None
    why: str
    probe_ms: dict[str, float] = field(default_factory=dict)  # auto: median ms per backend on the probe image

    def as_dict(self) -> dict:
        return asdict(self)


def probe_image(width: int, height: int, seed: int = 0) -> np.ndarray:
    """A textured gray image of the camera's size: smoothed noise, which gives FAST corners at every
    pyramid level as a real scene does (the extractor's cost depends on the size and the corners)."""
    rng = np.random.default_rng(seed)
    noise = rng.integers(0, 256, (height, width)).astype(np.float32)
    return np.clip(cv2.GaussianBlur(noise, (0, 0), 2.0) * 3.0 - 255.0, 0, 255).astype(np.uint8)


def _median_ms(fn, repeats: int) -> float:
    fn()  # warm-up: kernel build, buffers
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t) * 1e3)
    return float(np.median(times))


def _orb_devices(backend: str) -> list[str]:
    return [d.name for d in list_devices((backend,)) if "orb_extract" in d.jobs]


_AUTO_CACHE: dict[tuple, OrbChoice] = {}


def choose_orb_backend(requested: str, settings: tuple, width: int, height: int) -> OrbChoice:
    """The backend (and device) to extract with. A named backend must serve orb_extract here, else
    AccelJobError says why; `auto` measures numpy and each device backend on a probe image (once per
    process and settings) and keeps the fastest that gave no error."""
    if requested == POOL:
        return OrbChoice(requested, POOL, None, "the accelerator worker pool (its retry and local fallback)")
    if requested not in ORB_BACKENDS:
        raise AccelJobError(f"--accel {requested!r}: expected one of {', '.join(ORB_BACKENDS)}")
    if requested == "numpy":
        return OrbChoice(requested, "numpy", None, "asked for the reference")
    if requested != "auto":
        devices = _orb_devices(requested)
        if not devices:
            raise AccelJobError(f"--accel {requested}: no {requested} device here serves orb_extract "
                                f"(`hetslam accel devices` lists what there is)")
        return OrbChoice(requested, requested, devices[0], "asked for")
    key = (settings, width, height)
    if key not in _AUTO_CACHE:
        _AUTO_CACHE[key] = _measure_auto(settings, width, height)
    return _AUTO_CACHE[key]


def _measure_auto(settings: tuple, width: int, height: int) -> OrbChoice:
    candidates = [(b, d) for b in ORB_BACKENDS[2:] for d in _orb_devices(b)[:1]]
    if not candidates:
        return OrbChoice("auto", "numpy", None, "no device backend here serves orb_extract")
    image = probe_image(width, height)
    reference = ORBExtractor(*settings)
    probe = {"numpy": _median_ms(lambda: reference.extract(image), PROBE_REPEATS)}
    best = ("numpy", None)
    failed = []
    for backend, device in candidates:
        job = OrbJob(image, *settings)
        try:
            ms = _median_ms(lambda: run_job(job, backend, device), PROBE_REPEATS)
        except Exception as exc:  # a device that cannot run the job is not a candidate
            failed.append(f"{backend} ({device}): {exc}".splitlines()[0])
            continue
        probe[f"{backend}:{device}"] = ms
        if ms < probe["numpy" if best[1] is None else f"{best[0]}:{best[1]}"]:
            best = (backend, device)
    name = "numpy" if best[1] is None else f"{best[0]}:{best[1]}"
    others = ", ".join(f"{k} {v:.1f} ms" for k, v in probe.items() if k != name)
    why = f"fastest on a {width}x{height} probe image: {probe[name]:.1f} ms" + (f" (vs {others})" if others else "")
    if failed:
        why += "; not usable: " + "; ".join(failed)
    return OrbChoice("auto", best[0], best[1], why, probe)


def ransac_target(choice: OrbChoice) -> dict:
    """backend/device keyword arguments for the initializer's ransac_hf job: the device ORB extraction
    runs on, where it serves ransac_hf too (every backend gives the same answer), else the reference."""
    if choice.backend in ("numpy", POOL):
        return {}
    serves = any(d.name == choice.device and "ransac_hf" in d.jobs for d in list_devices((choice.backend,)))
    return {"backend": choice.backend, "device": choice.device} if serves else {}


class JobExtractor:
    """extract(gray) -> Keypoints on the chosen backend. A device that fails is dropped for the rest of
    the run: that frame and every later one go to the reference, after one logged line. With the
    pool choice, run_job (the service's WorkerPool.run_job) sends each frame to a worker."""

    def __init__(self, choice: OrbChoice, settings: tuple, run_job=None):
        if choice.backend == POOL and run_job is None:
            raise AccelJobError("accel 'pool' sends ORB extraction to the accelerator workers: it needs a worker "
                                "pool (the tracker service has one; `hetslam run` does not)")
        self.choice = choice
        self.settings = tuple(settings)
        self.pool_run_job = run_job
        self.reference = ORBExtractor(*settings)
        self.fallback: str | None = None  # why the device was dropped, once it was

    def extract(self, gray: np.ndarray) -> Keypoints:
        if self.choice.backend == "numpy" or self.fallback is not None:
            return self.reference.extract(gray)
        job = OrbJob(np.asarray(gray), *self.settings)
        validate_orb(job)  # a bad image is the caller's error on every backend, not a device failure
        try:
            if self.choice.backend == POOL:
                return self.pool_run_job(job).to_keypoints()
            return run_job(job, self.choice.backend, self.choice.device).to_keypoints()
        except Exception as exc:
            self.fallback = f"{self.choice.backend} ({self.choice.device}) failed: {exc}".splitlines()[0]
            log.warning("orb_extract: %s; extracting with the numpy reference from now on", self.fallback)
            return self.reference.extract(gray)
