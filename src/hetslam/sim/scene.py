"""Scenes of textured rectangles (walls, floor, ceiling, box faces) in a world frame with y down.

A Quad is the set {origin + a*edge_u + b*edge_v : a, b in [0,1]}; texel (s, t) of its texture sits at
a = (s + 0.5)/W, b = (t + 0.5)/H. It is seen from one side only: the one from which edge_u x edge_v
points away from the viewer, just as a camera's x (right) x y (down) = z points forward. So a viewer
sees texture columns run to the right and rows run down, unmirrored.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hetslam.sim.textures import dead_leaves_texture, mip_pyramid

TEXELS_PER_METRE = 200.0  # 5 mm texels: about one texel per pixel at 2.5 m for fx = 500


@dataclass
class Quad:
    origin: np.ndarray  # (3,) world
    edge_u: np.ndarray  # (3,)
    edge_v: np.ndarray  # (3,)
    mips: list[np.ndarray] = field(repr=False)  # texture pyramid, level 0 first
    name: str = ""

    normal: np.ndarray = field(init=False, repr=False)  # unit edge_u x edge_v: into the surface

    def __post_init__(self):
        n = np.cross(self.edge_u, self.edge_v)
        self.normal = n / np.linalg.norm(n)

    def point(self, a: float, b: float) -> np.ndarray:
        return self.origin + a * self.edge_u + b * self.edge_v


@dataclass
class Scene:
    quads: list[Quad]

    def ray_cast(self, origin: np.ndarray, direction: np.ndarray) -> tuple[float, int, float, float]:
        """Nearest hit of one ray seen from the front: (distance along direction, quad index, a, b), or
        (inf, -1, nan, nan). Used to check renders against the geometry."""
        best = (np.inf, -1, np.nan, np.nan)
        for i, q in enumerate(self.quads):
            n = np.cross(q.edge_u, q.edge_v)
            denom = n @ direction
            if denom <= 0:  # parallel or seen from behind
                continue
            lam = n @ (q.origin - origin) / denom
            if not 0 < lam < best[0]:
                continue
            rel = origin + lam * direction - q.origin
            uu, vv = q.edge_u @ q.edge_u, q.edge_v @ q.edge_v
            a, b = rel @ q.edge_u / uu, rel @ q.edge_v / vv
            if 0 <= a <= 1 and 0 <= b <= 1:
                best = (lam, i, a, b)
        return best


def textured_quad(origin, edge_u, edge_v, rng: np.random.Generator, name: str = "", gain: float = 1.0) -> Quad:
    origin, edge_u, edge_v = (np.asarray(x, dtype=np.float64) for x in (origin, edge_u, edge_v))
    w = max(16, int(round(np.linalg.norm(edge_u) * TEXELS_PER_METRE)))
    h = max(16, int(round(np.linalg.norm(edge_v) * TEXELS_PER_METRE)))
    tex = dead_leaves_texture(w, h, rng)
    if gain != 1.0:  # faces differ in brightness, as under real lighting
        tex = np.clip(tex.astype(np.float32) * gain, 0, 255).astype(np.uint8)
    return Quad(origin, edge_u, edge_v, mip_pyramid(tex), name)


def room(size_x: float, size_y: float, size_z: float, rng: np.random.Generator) -> list[Quad]:
    """Walls, floor and ceiling of a box room centred on x = z = 0, floor at y = +size_y/2 (y down),
    seen from inside."""
    x0, x1, y0, y1, z0, z1 = -size_x / 2, size_x / 2, -size_y / 2, size_y / 2, -size_z / 2, size_z / 2
    X, Y, Z = np.eye(3)
    g = lambda: float(rng.uniform(0.8, 1.1))  # noqa: E731
    return [
        textured_quad((x0, y0, z1), size_x * X, size_y * Y, rng, "wall +z", g()),
        textured_quad((x1, y0, z0), -size_x * X, size_y * Y, rng, "wall -z", g()),
        textured_quad((x0, y0, z0), size_z * Z, size_y * Y, rng, "wall -x", g()),
        textured_quad((x1, y0, z1), -size_z * Z, size_y * Y, rng, "wall +x", g()),
        textured_quad((x0, y1, z1), size_x * X, -size_z * Z, rng, "floor", g()),
        textured_quad((x0, y0, z0), size_x * X, size_z * Z, rng, "ceiling", g()),
    ]


def box(center, size, rng: np.random.Generator, name: str = "box", yaw_deg: float = 0.0) -> list[Quad]:
    """The five faces (no bottom) of a box seen from outside, rotated by yaw about the y axis."""
    c = np.asarray(center, dtype=np.float64)
    sx, sy, sz = size
    a = np.deg2rad(yaw_deg)
    R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    X, Y, Z = R[:, 0] * sx, R[:, 1] * sy, R[:, 2] * sz
    corner = c - (X + Y + Z) / 2  # (-x, -y (top), -z)
    g = lambda: float(rng.uniform(0.75, 1.15))  # noqa: E731
    return [
        textured_quad(corner, X, Y, rng, f"{name} -z", g()),
        textured_quad(corner + X + Z, -X, Y, rng, f"{name} +z", g()),
        textured_quad(corner + Z, -Z, Y, rng, f"{name} -x", g()),
        textured_quad(corner + X, Z, Y, rng, f"{name} +x", g()),
        textured_quad(corner, Z, X, rng, f"{name} top", g()),
    ]
