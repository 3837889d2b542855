"""Simulator scenarios: scene + camera path, rendered into the TUM RGB-D layout with exact ground truth.

World frame: y down (gravity), so x-z is the floor plane and the top view. Camera frame: x right, y
down, z forward. Every path moves less than 5 cm and 2 degrees per frame at 30 fps, and
(except `static`) translates tens of cm sideways within the first 20 frames, which gives a monocular
initializer several degrees of parallax at 2-5 m depth.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from hetslam.camera.pinhole import PinholeCamera
from hetslam.errors import HetslamError
from hetslam.io.trajectory import write_trajectory
from hetslam.sim.render import Renderer, finish_image
from hetslam.sim.scene import Quad, Scene, box, room, textured_quad

FPS = 30.0
CAMERA = PinholeCamera(fx=500.0, fy=500.0, cx=319.5, cy=239.5, width=640, height=480, fps=FPS, rgb=True)
ROOM_SIZE = (6.0, 3.0, 6.0)  # x, y (height), z in metres; floor at y = +1.5, camera near y = 0


class SimulatorError(HetslamError):
    """Unknown scenario or bad simulator arguments."""


def look_at(position, target) -> np.ndarray:
    """T_wc of a camera at `position` looking at `target`, no roll (camera x stays horizontal)."""
    c = np.asarray(position, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - c
    z /= np.linalg.norm(z)
    x = np.cross([0.0, 1.0, 0.0], z)  # world down x forward = right
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, y, z])
    T[:3, 3] = c
    return T


def _room_with_boxes(rng: np.random.Generator) -> Scene:
    floor = ROOM_SIZE[1] / 2
    quads: list[Quad] = room(*ROOM_SIZE, rng)
    # (centre x, z, size x, y, z, yaw): boxes on the floor at 2-5 m from the cameras, one shelf in the air
    for k, (x, z, sx, sy, sz, yaw) in enumerate([
        (-1.2, 1.0, 0.8, 0.8, 0.8, 20), (0.9, 1.8, 0.7, 1.2, 0.7, -15), (0.2, 0.2, 0.5, 0.5, 0.5, 40),
        (-2.0, -1.5, 0.9, 1.0, 0.6, 10), (2.0, -1.0, 0.6, 0.7, 0.9, -30), (-0.6, -2.3, 1.2, 0.6, 0.5, 0),
    ]):
        quads += box((x, floor - sy / 2, z), (sx, sy, sz), rng, f"box{k}", yaw)
    quads += box((1.8, -0.3, 2.5), (1.0, 0.3, 0.5), rng, "shelf", 0)
    return Scene(quads)


CORRIDOR_OUTER = 9.0   # the ring corridor: a 9 x 9 m floor round a 4 x 4 m block, 2.5 m wide, 3 m high
CORRIDOR_INNER = 4.0


def _ring_corridor(rng: np.random.Generator) -> Scene:
    # a corridor all round a block (an office floor round its lifts and stairs), with cupboards and
    # boxes against its walls; walking it, little stays in view for long, so scale drifts as on a road
    floor = ROOM_SIZE[1] / 2
    quads: list[Quad] = room(CORRIDOR_OUTER, ROOM_SIZE[1], CORRIDOR_OUTER, rng)
    quads += box((0.0, 0.0, 0.0), (CORRIDOR_INNER, ROOM_SIZE[1], CORRIDOR_INNER), rng, "block")
    for k, (x, z, sx, sy, sz, yaw) in enumerate([
        (1.5, -4.2, 0.8, 1.0, 0.5, 0), (4.2, -2.0, 0.5, 0.7, 0.9, 0), (4.2, 2.5, 0.5, 1.6, 1.0, 0),
        (-1.0, 4.2, 1.2, 0.8, 0.5, 0), (-4.2, 1.0, 0.5, 0.6, 0.7, 0), (-4.2, -2.8, 0.5, 1.2, 0.6, 0),
        (-2.2, -2.25, 0.4, 0.9, 0.4, 0),
    ]):
        quads += box((x, floor - sy / 2, z), (sx, sy, sz), rng, f"box{k}", yaw)
    return Scene(quads)


def _big_wall(rng: np.random.Generator) -> Scene:
    # 10 m x 7 m wall at z = 2.5, seen from z < 2.5 (edge_u x edge_v = +z points away from the camera)
    return Scene([textured_quad((-5.0, -3.5, 2.5), (10.0, 0, 0), (0, 7.0, 0), rng, "wall")])


def _sway(t: float) -> np.ndarray:
    """A smooth Lissajous-like sideways sway through the room, looking at the boxes."""
    w = 2 * np.pi
    pos = (1.0 * np.sin(w * t / 10), -0.1 + 0.1 * np.sin(w * t / 6), -1.8 + 0.3 * (1 - np.cos(w * t / 8)))
    target = (0.3 * np.sin(w * t / 9), 0.6, 2.0)
    return look_at(pos, target)


def _planar_path(n: int) -> np.ndarray:
    w = 2 * np.pi
    poses = []
    for i in range(n):
        t = i / FPS
        pos = (0.8 * np.sin(w * t / 10), 0.15 * np.sin(w * t / 7), 0.2 * (1 - np.cos(w * t / 9)))
        poses.append(look_at(pos, (0.3 * np.sin(w * t / 8), 0.1 * np.sin(w * t / 5), 2.5)))
    return np.asarray(poses)


def _nonplanar_path(n: int) -> np.ndarray:
    return np.asarray([_sway(i / FPS) for i in range(n)])


def _loop_path(n: int) -> np.ndarray:
    # a circle of radius 1 m facing outward (slightly down); the last pose equals the first
    poses = []
    for phi in np.linspace(0.0, 2 * np.pi, n):
        d = np.array([np.sin(phi), 0.0, np.cos(phi)])
        pos = 1.0 * d + (0, -0.05, 0)
        poses.append(look_at(pos, pos + d + (0, 0.25, 0)))
    return np.asarray(poses)


ORBIT_RADIUS = 1.3       # metres from the room's centre, +- ORBIT_WOBBLE (3 waves per turn)
ORBIT_WOBBLE = 0.1
ORBIT_BOB = 0.08         # metres up and down (2 waves per turn)
ORBIT_TURNS = 1.2        # once round, then 72 degrees on over the start
WALK_START_RAMP = 1 / 16  # fraction of the frames over which the orbit's and corridor's walks speed up from rest


def orbit_start_revisit(n: int) -> int:
    """The frame of the `orbit` scenario (n frames) nearest to its first pose again, a turn later."""
    return _start_revisit(n, ORBIT_TURNS)


def _start_revisit(n: int, turns: float) -> int:
    """The frame of a walk of `turns` laps (n frames) where it has gone once round."""
    return int(np.argmin(np.abs(_walk_angles(n, turns) - 2 * np.pi)))


def _walk_angles(n: int, turns: float) -> np.ndarray:
    # speed from rest to walking pace (sin^2) over the first frames, then constant
    u = np.arange(n) / max(n - 1, 1)
    ramp = max(WALK_START_RAMP, 1e-9)
    speed = np.sin(np.pi / 2 * np.minimum(1.0, u / ramp)) ** 2
    phi = np.cumsum(speed) - speed[0]
    return 2 * np.pi * turns * phi / phi[-1]


def _orbit_pose(p: float) -> np.ndarray:
    r = ORBIT_RADIUS + ORBIT_WOBBLE * np.sin(3 * p)
    pos = (r * np.sin(p), -0.1 + ORBIT_BOB * np.sin(2 * p), -r * np.cos(p))
    return look_at(pos, (0.0, 0.3, 0.0))


def _orbit_path(n: int) -> np.ndarray:
    # A hand-held loop round the room, as a person filming the middle of a room would walk it (the
    # TUM RGB-D fr3/long_office_household kind of loop): from rest 1.3 m in front of the boxes the
    # camera speeds up sideways, walks round the room's centre at 1.2-1.4 m looking at the middle
    # of the floor, bobbing 8 cm, and goes on 72 degrees past its start. The start is a sideways
    # translation, so a monocular map initializes within the first frames; the boxes' faces and the
    # walls behind them change all the way round, so the views overlap the first keyframes' again
    # only from about 30 degrees before the start on: there the drift shows as a jump, and a closed
    # loop as tracking on the first keyframes' map.
    return np.asarray([_orbit_pose(p) for p in _walk_angles(n, ORBIT_TURNS)])


CORRIDOR_CORNER = 1.25  # radius of the walk round each corner (the corridor's half width)
CORRIDOR_LAPS = 1.4     # once round, then a quarter lap on over the start
CORRIDOR_LOOK_OUT = 40.0  # degrees from the walking direction towards the outer wall
CORRIDOR_TABLE_STEP = 0.002  # metres between the centreline's tabulated points


def _corridor_centreline(laps: float, step: float = CORRIDOR_TABLE_STEP) -> tuple[np.ndarray, np.ndarray, float]:
    """(x-z positions (M,2), headings (M,) radians, lap length) of `laps` laps along the corridor's
    middle, every `step` metres: from the middle of its -z side heading +x, round the block
    anticlockwise seen from above (+x then +z), turning on arcs of CORRIDOR_CORNER."""
    half = (CORRIDOR_OUTER + CORRIDOR_INNER) / 4  # the centreline's half side
    straight = 2 * (half - CORRIDOR_CORNER)
    arc = np.pi / 2 * CORRIDOR_CORNER
    length = 4 * (straight + arc)
    s = np.arange(0.0, laps * length + 2 * step, step)
    # curvature 1/r on the four arcs, 0 on the straights; the walk starts half-way along a straight
    u = np.mod(s + straight / 2, straight + arc)
    turn = np.where(u >= straight, step / CORRIDOR_CORNER, 0.0)
    heading = np.cumsum(turn) - turn  # at s, before the step from s on: the table starts exactly at the start
    mid = heading + turn / 2  # each step along its mid-point heading
    moves = np.column_stack([np.cos(mid), np.sin(mid)]) * step
    xz = np.cumsum(moves, axis=0) - moves + (0.0, -half)
    return xz, heading, length


def corridor_start_revisit(n: int) -> int:
    """The frame of the `corridor` scenario (n frames) nearest to its first pose again, a lap later."""
    return _start_revisit(n, CORRIDOR_LAPS)


REVISITS = {"orbit": orbit_start_revisit, "corridor": corridor_start_revisit}  # scenario -> its revisit frame


def _corridor_path(n: int) -> np.ndarray:
    # A lap of the ring corridor as a robot or a person walking an office floor sees it, then on over
    # the start: from rest, at ~6 cm a frame (1.8 m/s), bobbing 3 cm, looking a little down and
    # CORRIDOR_LOOK_OUT to the outer wall's side of straight ahead. Looking straight ahead, a
    # monocular map does not start (forward motion: the H and F reconstructions stay ambiguous
    # for ~90 frames, measured); at 40 degrees the motion is 0.64 sideways.
    xz, heading, length = _corridor_centreline(CORRIDOR_LAPS)
    s = _walk_angles(n, CORRIDOR_LAPS) / (2 * np.pi) * length  # arc length walked at each frame
    k = np.minimum(np.round(s / CORRIDOR_TABLE_STEP).astype(int), len(heading) - 1)
    look = np.deg2rad(CORRIDOR_LOOK_OUT)
    poses = []
    for i, j in enumerate(k):
        ahead = np.array([np.cos(heading[j] - look), 0.15, np.sin(heading[j] - look)])  # -: to the outside
        pos = np.array([xz[j, 0], -0.1 + 0.03 * np.sin(2 * np.pi * s[i] / 1.4), xz[j, 1]])
        poses.append(look_at(pos, pos + ahead))
    return np.asarray(poses)


def kidnap_frames(n: int) -> tuple[int, int]:
    """(frame of the jump, earlier frame it jumps back to)."""
    jump = int(round(0.6 * n))
    return jump, min(20, jump // 4)


def _kidnap_sweep(i: float) -> np.ndarray:
    # a straight sideways sweep, 1.5 cm per frame, with a gentle bob
    x = -1.2 + 0.015 * i
    pos = (x, -0.1 + 0.05 * np.sin(i / 15.0), -1.8 + 0.1 * np.sin(i / 25.0))
    return look_at(pos, (0.5 * x, 0.6, 2.0))


def _kidnap_path(n: int) -> np.ndarray:
    jump, back = kidnap_frames(n)
    return np.asarray([_kidnap_sweep(i if i < jump else back + i - jump) for i in range(n)])


def _static_path(n: int) -> np.ndarray:
    return np.repeat(_sway(0.0)[None], n, axis=0)


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    scene: Callable[[np.random.Generator], Scene]
    path: Callable[[int], np.ndarray]
    frames: int


SCENARIOS = {
    s.name: s
    for s in [
        Scenario("planar", "a big textured wall seen from 2.3-2.7 m, camera swaying sideways", _big_wall, _planar_path, 200),
        Scenario("nonplanar", "a room with boxes at 2-5 m, camera swaying sideways", _room_with_boxes, _nonplanar_path, 200),
        Scenario("loop", "a 1 m circle facing outward in the room, ending at its first pose", _room_with_boxes, _loop_path, 300),
        Scenario("orbit", "a hand-held walk from rest round the room's centre looking at it, 1.2 turns (a loop "
                 "that comes back over its start)", _room_with_boxes, _orbit_path, 240),
        Scenario("corridor", "a walk from rest along a corridor round a block, 1.4 laps (a loop of 24 m that "
                 "comes back over its start and goes on along it)", _ring_corridor, _corridor_path, 548),
        Scenario("kidnap", "a sideways sweep, then a jump back to a pose seen at frame 20", _room_with_boxes, _kidnap_path, 240),
        Scenario("static", "the camera does not move at all", _room_with_boxes, _static_path, 90),
    ]
}


def scenario_poses(name: str, frames: int | None = None) -> np.ndarray:
    """Ground-truth T_wc (N,4,4) of a scenario, without rendering."""
    sc = _scenario(name)
    n = sc.frames if frames is None else int(frames)
    if n < 2:
        raise SimulatorError(f"frames must be at least 2, got {n}")
    return sc.path(n)


def build_scene(name: str, seed: int = 0) -> Scene:
    return _scenario(name).scene(np.random.default_rng(seed))


def _scenario(name: str) -> Scenario:
    if name not in SCENARIOS:
        raise SimulatorError(f"unknown scenario '{name}', expected one of {', '.join(SCENARIOS)}")
    return SCENARIOS[name]


def settings_text(camera: PinholeCamera = CAMERA, n_features: int = 1000) -> str:
    """An ORB-SLAM2 settings file (OpenCV FileStorage YAML) for the simulator's camera."""
    return f"""%YAML:1.0

# hetslam simulator camera: pinhole, no distortion, {camera.width}x{camera.height} gray images
Camera.fx: {camera.fx}
Camera.fy: {camera.fy}
Camera.cx: {camera.cx}
Camera.cy: {camera.cy}

Camera.k1: 0.0
Camera.k2: 0.0
Camera.p1: 0.0
Camera.p2: 0.0

Camera.width: {camera.width}
Camera.height: {camera.height}

# Camera frames per second
Camera.fps: {camera.fps}

# Color order of the images (0: BGR, 1: RGB. It is ignored if images are grayscale)
Camera.RGB: 1

ORBextractor.nFeatures: {n_features}
ORBextractor.scaleFactor: 1.2
ORBextractor.nLevels: 8
ORBextractor.iniThFAST: 20
ORBextractor.minThFAST: 7
"""


def render_scenario(name: str, out_dir: str | os.PathLike, seed: int = 0, frames: int | None = None,
                    depth: bool = False, noise_sigma: float = 1.0, progress: Callable[[int, int], None] | None = None) -> Path:
    """Render a scenario into out_dir in the TUM RGB-D layout; returns out_dir.

    Writes rgb/NNNNNN.png, rgb.txt, groundtruth.txt (TUM format, T_wc), settings.yaml (ORB-SLAM2
    format), scenario.json, and with depth=True depth/NNNNNN.png (16-bit, metres x 5000) + depth.txt.
    """
    sc = _scenario(name)
    poses = scenario_poses(name, frames)
    n = len(poses)
    out = Path(out_dir)
    rgb_dir = out / "rgb"
    try:
        rgb_dir.mkdir(parents=True, exist_ok=True)
        if depth:
            (out / "depth").mkdir(exist_ok=True)
    except OSError as exc:
        raise SimulatorError(f"{out}: cannot create output folder ({exc.strerror})") from None
    start = time.perf_counter()
    scene = sc.scene(np.random.default_rng(seed))
    renderer = Renderer(scene, CAMERA.K, CAMERA.width, CAMERA.height)
    noise_rng = np.random.default_rng([seed, 1])
    stamps = np.arange(n) / FPS
    rgb_lines, depth_lines = [], []
    for i, T_wc in enumerate(poses):
        image, z = renderer.render(np.linalg.inv(T_wc))
        name_i = f"{i:06d}.png"
        cv2.imwrite(str(rgb_dir / name_i), finish_image(image, noise_rng, noise_sigma=noise_sigma),
                    [cv2.IMWRITE_PNG_COMPRESSION, 1])
        rgb_lines.append(f"{stamps[i]:.6f} rgb/{name_i}")
        if depth:
            cv2.imwrite(str(out / "depth" / name_i), np.clip(np.round(z * 5000.0), 0, 65535).astype(np.uint16))
            depth_lines.append(f"{stamps[i]:.6f} depth/{name_i}")
        if progress is not None:
            progress(i + 1, n)
    head = f"hetslam sim {name} --seed {seed} --frames {n}: {sc.description}"
    (out / "rgb.txt").write_text(f"# color images\n# {head}\n# timestamp filename\n" + "\n".join(rgb_lines) + "\n")
    if depth:
        (out / "depth.txt").write_text(
            f"# depth maps (16-bit, metres x 5000)\n# {head}\n# timestamp filename\n" + "\n".join(depth_lines) + "\n")
    write_trajectory(out / "groundtruth.txt", stamps, poses, "tum",
                     comment=f"ground truth trajectory: T_wc, world y down, camera x right y down z forward\n{head}\n"
                             "timestamp tx ty tz qx qy qz qw")
    (out / "settings.yaml").write_text(settings_text())
    meta = {"scenario": name, "description": sc.description, "seed": seed, "frames": n, "fps": FPS,
            "camera": {"fx": CAMERA.fx, "fy": CAMERA.fy, "cx": CAMERA.cx, "cy": CAMERA.cy,
                       "width": CAMERA.width, "height": CAMERA.height},
            "noise_sigma": noise_sigma, "render_seconds": round(time.perf_counter() - start, 3)}
    if name == "kidnap":
        meta["kidnap_frame"], meta["kidnap_back_to_frame"] = kidnap_frames(n)
    if name in REVISITS:
        meta["revisit_frame"] = REVISITS[name](n)
    (out / "scenario.json").write_text(json.dumps(meta, indent=2) + "\n")
    return out
