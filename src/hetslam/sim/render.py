"""Render a Scene through a pinhole camera: per tile a homography warp of a mip level, a z-buffer.

Every quad is cut into tiles of at most TILE_METRES so each tile can pick its own mip level (the one
whose texels are about one pixel wide there: no aliasing far away, no blur nearby). A plane maps to
the image by a homography, so cv2.warpPerspective renders a tile exactly; the tile's polygon, clipped
to z > NEAR (walls around the camera reach behind it), masks the warp; and the inverse depth of a
plane is affine in (u, v), so a z-buffer of 1/z costs one multiply-add per pixel.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from hetslam.sim.scene import Scene

TILE_METRES = 0.75
NEAR = 0.02
BACKGROUND = 128.0


@dataclass(frozen=True)
class Tile:
    quad: int
    a0: float
    a1: float
    b0: float
    b1: float


def scene_tiles(scene: Scene) -> tuple[list[Tile], np.ndarray]:
    """Tiles and their world corners (T, 4, 3) in polygon order."""
    tiles, corners = [], []
    for qi, q in enumerate(scene.quads):
        nu = max(1, int(np.ceil(np.linalg.norm(q.edge_u) / TILE_METRES)))
        nv = max(1, int(np.ceil(np.linalg.norm(q.edge_v) / TILE_METRES)))
        for i in range(nu):
            for j in range(nv):
                t = Tile(qi, i / nu, (i + 1) / nu, j / nv, (j + 1) / nv)
                tiles.append(t)
                corners.append([q.point(t.a0, t.b0), q.point(t.a1, t.b0), q.point(t.a1, t.b1), q.point(t.a0, t.b1)])
    return tiles, np.asarray(corners, dtype=np.float64)


def _clip_near(poly: np.ndarray) -> np.ndarray:
    """Sutherland-Hodgman clip of a camera-frame polygon (N,3) to z >= NEAR."""
    out = []
    n = len(poly)
    for i in range(n):
        p, q = poly[i], poly[(i + 1) % n]
        pin, qin = p[2] >= NEAR, q[2] >= NEAR
        if pin:
            out.append(p)
        if pin != qin:
            s = (NEAR - p[2]) / (q[2] - p[2])
            out.append(p + s * (q - p))
    return np.asarray(out) if out else np.empty((0, 3))


class Renderer:
    """Renders one scene for one camera; holds the tiling and pixel grids between frames."""

    def __init__(self, scene: Scene, K: np.ndarray, width: int, height: int):
        self.scene = scene
        self.K = np.asarray(K, dtype=np.float64)
        self.width, self.height = int(width), int(height)
        self.tiles, self.corners = scene_tiles(scene)
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        self._xn = ((np.arange(self.width) - cx) / fx).astype(np.float32)  # normalized x per column
        self._yn = ((np.arange(self.height) - cy) / fy).astype(np.float32)

    def render(self, T_cw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(image (H,W) float32 in [0,255] before blur/noise, depth (H,W) float32 metres, 0 = nothing)."""
        R, t = T_cw[:3, :3], T_cw[:3, 3]
        K, W, H = self.K, self.width, self.height
        fx = K[0, 0]
        image = np.full((H, W), BACKGROUND, np.float32)
        inv_depth = np.zeros((H, W), np.float32)
        cam = self.corners @ R.T + t  # (T,4,3)
        # cheap frustum cull before the per-tile work: all corners behind, or all beyond one image side
        z = cam[..., 2]
        zc = np.maximum(z, NEAR)
        u = K[0, 0] * cam[..., 0] / zc + K[0, 2]
        v = K[1, 1] * cam[..., 1] / zc + K[1, 2]
        front = z >= NEAR
        keep = front.any(1)
        keep &= ~((front & (u < 0)).all(1) & front.all(1)) & ~((front & (u > W)).all(1) & front.all(1))
        keep &= ~((front & (v < 0)).all(1) & front.all(1)) & ~((front & (v > H)).all(1) & front.all(1))
        for ti in np.flatnonzero(keep):
            self._draw_tile(self.tiles[ti], cam[ti], R, t, fx, image, inv_depth)
        depth = np.where(inv_depth > 0, 1.0 / np.maximum(inv_depth, 1e-12), 0.0).astype(np.float32)
        return image, depth

    def _draw_tile(self, tile: Tile, cam: np.ndarray, R, t, fx, image, inv_depth) -> None:
        q = self.scene.quads[tile.quad]
        n_c = R @ q.normal
        d_c = n_c @ cam[0]  # plane n_c . X = d_c; seen from its front when d_c > 0
        if d_c <= 1e-9:
            return
        poly = _clip_near(cam)
        if len(poly) < 3:
            return
        uv = (poly[:, :2] / poly[:, 2:3]) * (self.K[0, 0], self.K[1, 1]) + (self.K[0, 2], self.K[1, 2])
        x0, y0 = max(0, int(np.floor(uv[:, 0].min()))), max(0, int(np.floor(uv[:, 1].min())))
        x1, y1 = min(self.width, int(np.ceil(uv[:, 0].max())) + 1), min(self.height, int(np.ceil(uv[:, 1].max())) + 1)
        if x1 <= x0 or y1 <= y0:
            return
        # mip level: texels per pixel at the nearest visible point, geometric mean over the two axes
        # (the one along the slant is stretched by 1/cos of the incidence angle)
        tex0 = q.mips[0]
        h0, w0 = tex0.shape
        texel = np.linalg.norm(q.edge_u) / w0
        z_near = poly[:, 2].min()
        cos_inc = abs(d_c) / max(np.linalg.norm(poly, axis=1).min(), 1e-9)
        rho = z_near / fx / texel / np.sqrt(max(cos_inc, 0.05))
        level = int(min(len(q.mips) - 1, max(0, np.floor(np.log2(max(rho, 1e-9)) + 0.5))))
        tex = q.mips[level]
        step = float(1 << level)
        # crop the texels of this tile (+ margin for the interpolation); pyrDown puts level-L texel s
        # at level-0 texel 2^L s, i.e. quad coordinate a = (2^L s + 0.5) / w0
        hl, wl = tex.shape
        s_lo = int(np.clip(np.floor((tile.a0 * w0 - 0.5) / step) - 2, 0, wl - 1))
        s_hi = int(np.clip(np.ceil((tile.a1 * w0 - 0.5) / step) + 3, s_lo + 1, wl))
        t_lo = int(np.clip(np.floor((tile.b0 * h0 - 0.5) / step) - 2, 0, hl - 1))
        t_hi = int(np.clip(np.ceil((tile.b1 * h0 - 0.5) / step) + 3, t_lo + 1, hl))
        crop = tex[t_lo:t_hi, s_lo:s_hi]
        M = np.column_stack([
            step * q.edge_u / w0,
            step * q.edge_v / h0,
            q.origin + (step * s_lo + 0.5) / w0 * q.edge_u + (step * t_lo + 0.5) / h0 * q.edge_v,
        ])
        G = R @ M
        G[:, 2] += t
        Hm = np.array([[1, 0, -x0], [0, 1, -y0], [0, 0, 1]], float) @ self.K @ G
        rw, rh = x1 - x0, y1 - y0
        warped = cv2.warpPerspective(crop, Hm, (rw, rh), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        mask = np.zeros((rh, rw), np.uint8)
        shift = 4
        pts = np.round((uv - (x0, y0)) * (1 << shift)).astype(np.int64)
        pts = np.clip(pts, -(1 << 26), 1 << 26).astype(np.int32)
        cv2.fillPoly(mask, [pts], 1, cv2.LINE_8, shift)
        # 1/z = n_c . (x_n, y_n, 1) / d_c on this plane
        iz = (n_c[0] * self._xn[x0:x1][None, :] + n_c[1] * self._yn[y0:y1][:, None] + n_c[2]) / d_c
        zroi = inv_depth[y0:y1, x0:x1]
        win = (mask > 0) & (iz > zroi)
        zroi[win] = iz[win]
        image[y0:y1, x0:x1][win] = warped[win]


def finish_image(image: np.ndarray, rng: np.random.Generator | None, blur_sigma: float = 0.6,
                 noise_sigma: float = 1.0) -> np.ndarray:
    """Optics (a slight Gaussian blur), then sensor noise, then 8 bits."""
    out = cv2.GaussianBlur(image, (0, 0), blur_sigma) if blur_sigma > 0 else image
    if rng is not None and noise_sigma > 0:
        out = out + rng.normal(0.0, noise_sigma, out.shape).astype(np.float32)
    return np.clip(np.round(out), 0, 255).astype(np.uint8)
