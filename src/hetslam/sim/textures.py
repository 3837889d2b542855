"""Procedural textures for the simulator: a dead-leaves model of random shapes plus multi-scale noise.

Dead leaves (occluding shapes whose sizes follow a power law r^-3) are scale invariant, so an image
of them shows corners at every pyramid level and at every viewing distance, and no two patches look
alike: what ORB needs to find and match features. Anti-aliased edges and a mip pyramid
(cv2.pyrDown, Gaussian then decimate) keep rendered images free of aliasing.
"""

from __future__ import annotations

import cv2
import numpy as np


def _power_law_radii(rng: np.random.Generator, n: int, r_min: float, r_max: float) -> np.ndarray:
    # inverse CDF of p(r) ~ r^-3 on [r_min, r_max]
    u = rng.random(n)
    return (r_min**-2 - u * (r_min**-2 - r_max**-2)) ** -0.5


def _smooth_noise(rng: np.random.Generator, height: int, width: int, cell: int) -> np.ndarray:
    """Value noise: random values on a coarse grid (one per `cell` texels), bicubic upsampled, in [-1, 1]."""
    gh, gw = max(2, height // cell + 2), max(2, width // cell + 2)
    coarse = rng.uniform(-1.0, 1.0, (gh, gw)).astype(np.float32)
    return cv2.resize(coarse, (width, height), interpolation=cv2.INTER_CUBIC)


def dead_leaves_texture(width: int, height: int, rng: np.random.Generator, r_min: float = 3.0,
                        coverage: float = 2.0) -> np.ndarray:
    """(height, width) uint8 texture."""
    img = np.empty((height, width), np.uint8)
    img[:] = rng.integers(60, 200)
    r_max = max(r_min * 2, min(width, height) / 5.0)
    mean_r2 = 2.0 * np.log(r_max / r_min) / (r_min**-2 - r_max**-2)
    n = int(coverage * width * height / (np.pi * mean_r2)) + 1
    radii = _power_law_radii(rng, n, r_min, r_max)
    kinds = rng.integers(0, 4, n)
    centers = rng.uniform(0, 1, (n, 2)) * (width, height)
    grays = rng.integers(15, 241, n)
    angles = rng.uniform(0, 180, n)
    aspects = rng.uniform(0.35, 1.0, n)
    shift = 4  # sub-texel precision of the drawing calls
    scale = 1 << shift
    for r, kind, (cx, cy), g, ang, asp in zip(radii, kinds, centers, grays, angles, aspects):
        g = int(g)
        c = (int(cx * scale), int(cy * scale))
        if kind == 0:  # ellipse
            cv2.ellipse(img, c, (int(r * scale), int(r * asp * scale)), float(ang), 0, 360, g, -1, cv2.LINE_AA, shift)
        elif kind == 3 and r > 6:  # a line: thin occluder, gives long straight edges and X/T junctions
            a = np.deg2rad(ang)
            d = np.array([np.cos(a), np.sin(a)]) * r * 1.5
            p1 = (int((cx - d[0]) * scale), int((cy - d[1]) * scale))
            p2 = (int((cx + d[0]) * scale), int((cy + d[1]) * scale))
            cv2.line(img, p1, p2, g, max(1, int(r * 0.15)), cv2.LINE_AA, shift)
        else:  # rotated rectangle (kind 1, and small lines) or triangle (kind 2)
            a = np.deg2rad(ang)
            if kind == 2:
                t = a + np.array([0.0, 2.1, 4.2]) + rng.uniform(-0.4, 0.4, 3)
                pts = np.stack([cx + r * np.cos(t), cy + r * np.sin(t)], axis=1)
            else:
                ca, sa = np.cos(a), np.sin(a)
                local = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * (r, r * asp)
                pts = local @ np.array([[ca, sa], [-sa, ca]]) + (cx, cy)
            cv2.fillPoly(img, [np.round(pts * scale).astype(np.int32)], g, cv2.LINE_AA, shift)
    out = img.astype(np.float32)
    # slow shading and fine grain: breaks up flat areas so no region is textureless
    out += 25.0 * _smooth_noise(rng, height, width, 97) + 10.0 * _smooth_noise(rng, height, width, 11)
    out += rng.normal(0.0, 4.0, out.shape).astype(np.float32)
    return np.clip(out, 0, 255).astype(np.uint8)


def mip_pyramid(texture: np.ndarray, min_size: int = 8) -> list[np.ndarray]:
    """[level 0, level 1 (half size), ...] float32, each Gaussian-filtered before decimation."""
    levels = [texture.astype(np.float32)]
    while min(levels[-1].shape[:2]) >= 2 * min_size:
        levels.append(cv2.pyrDown(levels[-1]))
    return levels
