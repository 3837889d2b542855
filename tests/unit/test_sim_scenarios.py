"""Simulator: camera paths keep to their promises; output is deterministic; images agree with the ground truth."""

import json

import cv2
import numpy as np
import pytest

from hetslam.io.datasets import open_dataset
from hetslam.io.settings import load_settings
from hetslam.io.trajectory import read_trajectory
from hetslam.sim import (CAMERA, SCENARIOS, SimulatorError, build_scene, corridor_start_revisit, kidnap_frames,
                         orbit_start_revisit, render_scenario, scenario_poses)


def rotation_deg(R):
    return np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))


def relative(Ta, Tb):
    return np.linalg.inv(Ta) @ Tb


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_paths_move_moderately_and_translate_early(name):
    P = scenario_poses(name)
    assert 150 <= len(P) <= (548 if name == "corridor" else 300) or name == "static"
    np.testing.assert_allclose(P[:, :3, :3] @ P[:, :3, :3].transpose(0, 2, 1), np.broadcast_to(np.eye(3), (len(P), 3, 3)), atol=1e-12)
    steps = [relative(P[i], P[i + 1]) for i in range(len(P) - 1)]
    jump = kidnap_frames(len(P))[0] - 1 if name == "kidnap" else -1
    # the corridor is walked at 1.8 m/s and turns its corners at up to 3 degrees a frame
    max_step, max_turn = (0.07, 3.0) if name == "corridor" else (0.05, 2.0)
    for i, D in enumerate(steps):
        if i != jump:
            assert np.linalg.norm(D[:3, 3]) < max_step and rotation_deg(D[:3, :3]) < max_turn, f"frame {i}"
    baseline = np.linalg.norm(P[20, :3, 3] - P[0, :3, 3])
    if name == "static":
        assert baseline == 0 and all(np.array_equal(T, P[0]) for T in P)
    else:
        assert baseline > 0.15  # tens of cm at 2-5 m depth: several degrees of parallax for initialization
    if name == "corridor":  # in the corridor between the 4 m block and the 9 m walls, away from both
        ring = np.abs(P[:, [0, 2], 3]).max(axis=1)
        assert ring.min() > 2.5 and ring.max() < 4.0 and np.abs(P[:, 1, 3]).max() < 1.0
    elif name != "planar":  # inside the 6 x 3 x 6 m room, away from its walls
        assert np.abs(P[:, [0, 2], 3]).max() < 2.5 and np.abs(P[:, 1, 3]).max() < 1.0


def test_loop_returns_to_start_and_kidnap_jumps_to_a_seen_pose():
    P = scenario_poses("loop")
    np.testing.assert_allclose(P[-1], P[0], atol=1e-12)
    assert np.linalg.norm(P[len(P) // 2, :3, 3] - P[0, :3, 3]) > 1.5  # it does go around
    K = scenario_poses("kidnap")
    jump, back = kidnap_frames(len(K))
    np.testing.assert_allclose(K[jump], K[back], atol=1e-12)
    assert np.linalg.norm(K[jump, :3, 3] - K[jump - 1, :3, 3]) > 1.0


def test_orbit_starts_from_rest_walks_round_looking_in_and_comes_back_over_its_start():
    P = scenario_poses("orbit")
    centres = P[:, :3, 3]
    assert np.linalg.norm(centres[1] - centres[0]) < 0.002  # from rest
    step = centres[20] - centres[0]
    assert np.linalg.norm(step) > 0.4 and step @ P[0, :3, 0] > 0.95 * np.linalg.norm(step)  # sideways: a translation start
    k = orbit_start_revisit(len(P))
    assert 0.8 * len(P) < k < 0.9 * len(P)  # once round, then 72 degrees more over the start
    assert np.linalg.norm(centres[k] - centres[0]) < 0.03 and rotation_deg(relative(P[0], P[k])[:3, :3]) < 1.5
    # half-way round the camera is on the far side of the room, looking back the other way
    half = k // 2
    assert np.linalg.norm(centres[half] - centres[0]) > 2.2
    a, b = P[half, [0, 2], 2], P[0, [0, 2], 2]  # optical axes seen from above
    assert a @ b < -0.99 * np.linalg.norm(a) * np.linalg.norm(b)
    # the path goes round the centre: the heading angle about the room's y axis only grows
    heading = np.unwrap(np.arctan2(centres[:, 0], -centres[:, 2]))
    assert np.all(np.diff(heading) >= 0) and heading[-1] > 2.1 * np.pi
    # every camera looks at the middle of the room (the same point on its optical axis)
    to_middle = np.array([0.0, 0.3, 0.0]) - centres
    cos = np.einsum("ij,ij->i", to_middle / np.linalg.norm(to_middle, axis=1, keepdims=True), P[:, :3, 2])
    assert cos.min() > 0.9999


def test_corridor_walks_once_round_the_block_from_rest_and_comes_back_over_its_start():
    P = scenario_poses("corridor")
    centres = P[:, :3, 3]
    assert np.linalg.norm(centres[1] - centres[0]) < 0.002  # from rest
    k = corridor_start_revisit(len(P))
    assert 0.7 * len(P) < k < 0.75 * len(P)  # a lap, then 40 % more over the start and on
    assert np.linalg.norm(centres[k] - centres[0]) < 0.03 and rotation_deg(relative(P[0], P[k])[:3, :3]) < 1.5
    # round the block anticlockwise seen from above (x then z): the bearing from the middle only grows
    bearing = np.unwrap(np.arctan2(centres[:, 2], centres[:, 0]))
    assert np.all(np.diff(bearing) >= 0) and bearing[-1] - bearing[0] > 2.7 * np.pi
    # looking 40 degrees from the walking direction, to the outer wall's side
    walk = np.diff(centres[:, [0, 2]], axis=0)[5:]  # from frame 5 on: at rest the walk has no direction
    look = P[5:-1][:, [0, 2], 2]
    cos = np.einsum("ij,ij->i", walk, look) / (np.linalg.norm(walk, axis=1) * np.linalg.norm(look, axis=1))
    assert np.allclose(np.degrees(np.arccos(cos)), 40.0, atol=3.0)
    outward = np.einsum("ij,ij->i", look, centres[5:-1][:, [0, 2]])
    assert np.all(outward > 0)


def test_bad_arguments():
    with pytest.raises(SimulatorError, match="unknown scenario 'cave', expected one of planar, nonplanar"):
        scenario_poses("cave")
    with pytest.raises(SimulatorError, match="frames must be at least 2, got 1"):
        scenario_poses("loop", 1)


def test_deterministic_by_seed(tmp_path):
    a = render_scenario("planar", tmp_path / "a", seed=5, frames=2)
    b = render_scenario("planar", tmp_path / "b", seed=5, frames=2)
    c = render_scenario("planar", tmp_path / "c", seed=6, frames=2)
    for name in ["rgb/000000.png", "rgb/000001.png", "groundtruth.txt", "rgb.txt", "settings.yaml"]:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    assert (a / "rgb/000001.png").read_bytes() != (c / "rgb/000001.png").read_bytes()
    assert (a / "groundtruth.txt").read_text().replace("seed 5", "") == (c / "groundtruth.txt").read_text().replace("seed 6", "")


@pytest.fixture(scope="module")
def nonplanar(tmp_path_factory):
    out = render_scenario("nonplanar", tmp_path_factory.mktemp("np"), seed=3, frames=16, depth=True, noise_sigma=0.0)
    return out, build_scene("nonplanar", seed=3)


def test_output_is_a_tum_dataset_with_its_settings(nonplanar):
    out, _ = nonplanar
    ds = open_dataset(out)
    assert ds.layout == "tum" and len(ds) == 16 and ds.image_size == (640, 480)
    stamps, T = read_trajectory(ds.groundtruth_path)
    np.testing.assert_allclose(stamps, ds.timestamps, atol=1e-6)
    np.testing.assert_allclose(T, scenario_poses("nonplanar", 16), atol=1e-7)
    cam = load_settings(out / "settings.yaml").camera
    assert (cam.fx, cam.cx, cam.width, cam.height) == (CAMERA.fx, CAMERA.cx, 640, 480)
    assert json.loads((out / "scenario.json").read_text())["frames"] == 16


def _patch(img, u, v, r=4):
    x, y = int(round(u)), int(round(v))
    return img[y - r : y + r + 1, x - r : x + r + 1].astype(np.float64)


def _ncc(a, b):
    a, b = a - a.mean(), b - b.mean()
    return float((a * b).sum() / (np.sqrt((a * a).sum() * (b * b).sum()) + 1e-9))


def test_images_agree_with_ground_truth_poses_and_scene_geometry(nonplanar):
    out, scene = nonplanar
    _, T_wc = read_trajectory(out / "groundtruth.txt")
    img0 = cv2.imread(str(out / "rgb/000000.png"), 0)
    img1 = cv2.imread(str(out / "rgb/000015.png"), 0)
    depth0 = cv2.imread(str(out / "depth/000000.png"), cv2.IMREAD_UNCHANGED) / 5000.0
    rng = np.random.default_rng(0)
    K, Kinv = CAMERA.K, np.linalg.inv(CAMERA.K)
    depth_ok, ncc_true, ncc_wrong = 0, [], []
    wrong = T_wc[15].copy()
    wrong[:3, 3] += wrong[:3, 0] * 0.03  # the true pose moved 3 cm sideways: ~7 px at 2-5 m
    n = 150
    for u, v in rng.uniform([20, 20], [620, 460], (n, 2)):
        ray_c = Kinv @ [u, v, 1.0]
        lam, qi, _, _ = scene.ray_cast(T_wc[0][:3, 3], T_wc[0][:3, :3] @ ray_c)  # independent of the renderer
        assert qi >= 0  # a closed room: every ray hits something
        z = lam  # ray_c has z = 1, so the distance along it is the depth
        depth_ok += abs(depth0[int(round(v)), int(round(u))] - z) < 0.01
        X = T_wc[0][:3, 3] + lam * (T_wc[0][:3, :3] @ ray_c)
        for T, bucket in ((T_wc[15], ncc_true), (wrong, ncc_wrong)):
            Xc = np.linalg.inv(T)[:3] @ np.append(X, 1)
            p = K @ (Xc / Xc[2])
            if 10 < p[0] < 630 and 10 < p[1] < 470:
                bucket.append(_ncc(_patch(img0, u, v), _patch(img1, p[0], p[1])))
    assert depth_ok >= 0.9 * n  # misses only at depth edges (pixel rounding)
    assert len(ncc_true) > 80
    assert np.median(ncc_true) > 0.8
    assert np.median(ncc_wrong) < 0.5


def test_orb_features_everywhere_and_two_view_geometry_recovers_the_motion(nonplanar):
    out, _ = nonplanar
    _, T_wc = read_trajectory(out / "groundtruth.txt")
    img0 = cv2.imread(str(out / "rgb/000000.png"), 0)
    img1 = cv2.imread(str(out / "rgb/000015.png"), 0)
    orb = cv2.ORB_create(1000, 1.2, 8)
    k0, d0 = orb.detectAndCompute(img0, None)
    k1, d1 = orb.detectAndCompute(img1, None)
    assert len(k0) > 900 and len({k.octave for k in k0}) >= 7  # rich texture at every pyramid level
    fast = cv2.FastFeatureDetector_create(20)
    for y in range(0, 480, 160):  # corners in every part of the image, not just a few busy regions
        for x in range(0, 640, 160):
            assert len(fast.detect(img0[y : y + 160, x : x + 160])) > 50, (x, y)
    matches = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True).match(d0, d1)
    x0 = np.float64([k0[m.queryIdx].pt for m in matches])
    x1 = np.float64([k1[m.trainIdx].pt for m in matches])
    T10 = np.linalg.inv(T_wc[15]) @ T_wc[0]  # frame 0 -> frame 15
    # matches obey the epipolar geometry of the ground-truth poses to ORB's keypoint precision
    assert np.median(sampson_px(fundamental(T10), x0, x1)) < 0.6
    off = T10.copy()
    off[:3, :3] = cv2.Rodrigues(np.array([np.radians(0.5), 0.0, 0.0]))[0] @ off[:3, :3]
    assert np.median(sampson_px(fundamental(off), x0, x1)) > 1.5  # 0.5 degree of pitch error shows (yaw would hide along the horizontal epipolar lines)
    E, mask = cv2.findEssentialMat(x0, x1, CAMERA.K, cv2.RANSAC, 0.999, 1.0)
    _, R, t, _ = cv2.recoverPose(E, x0, x1, CAMERA.K, mask=mask)
    assert rotation_deg(R.T @ T10[:3, :3]) < 0.5
    t_true = T10[:3, 3] / np.linalg.norm(T10[:3, 3])
    assert np.degrees(np.arccos(np.clip(t.ravel() @ t_true, -1, 1))) < 3.0


def fundamental(T21):
    t = T21[:3, 3]
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    Kinv = np.linalg.inv(CAMERA.K)
    return Kinv.T @ tx @ T21[:3, :3] @ Kinv


def sampson_px(F, x1, x2):
    h1, h2 = np.c_[x1, np.ones(len(x1))], np.c_[x2, np.ones(len(x2))]
    Fx1, Ftx2 = h1 @ F.T, h2 @ F
    num = np.sum(h2 * Fx1, axis=1) ** 2
    return np.sqrt(num / (Fx1[:, 0] ** 2 + Fx1[:, 1] ** 2 + Ftx2[:, 0] ** 2 + Ftx2[:, 1] ** 2))
