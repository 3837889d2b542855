import cv2
import numpy as np
import pytest

from hetslam.features import FeatureError, ORBExtractor, hamming_pairs, match_by_descriptors
from hetslam.features.fast_cells import EDGE_THRESHOLD
from hetslam.features.orientation import circle_umax, ic_angles
from hetslam.features.pyramid import build_pyramid, features_per_level, level_scales, level_sizes, level_to_image

from _features_synth import apply_h, similarity, texture, warp


def test_level_tables_follow_orbslam2():
    s, s2, inv = level_scales(1.2, 8)
    assert np.allclose(s, 1.2 ** np.arange(8)) and np.allclose(s2, s**2) and np.allclose(inv * s2, 1)
    budget = features_per_level(2000, 1.2, 8)
    assert budget.sum() == 2000
    assert budget[0] == round(2000 * (1 - 1 / 1.2) / (1 - (1 / 1.2) ** 8))
    assert np.all(np.diff(budget[:-1]) < 0)
    assert level_sizes(1226, 370, s)[1] == (1022, 308)
    with pytest.raises(FeatureError):
        level_scales(1.0, 8)


def test_level_coordinates_map_back_to_where_the_level_0_pixel_is():
    # a smooth blob at a known sub-pixel place (float image: no quantization); at every level its
    # centroid mapped back lands on it, where ORB-SLAM2's x * scaleFactor**level misses by
    # 0.3-1.6 px (the pixel-centre offset plus the rounding of the level sizes; measured)
    h, w, x0, y0 = 480, 640, 301.3, 187.6
    yy, xx = np.indices((h, w))
    image = (40 + 200 * np.exp(-((xx - x0) ** 2 + (yy - y0) ** 2) / (2 * 10.0**2))).astype(np.float32)
    scales, _, _ = level_scales(1.2, 8)
    for level, img in enumerate(build_pyramid(image, scales)):
        weight = img.astype(np.float64) - 40
        ly, lx = np.indices(img.shape)
        cx, cy = (weight * lx).sum() / weight.sum(), (weight * ly).sum() / weight.sum()
        uv = level_to_image(np.array([cx]), np.array([cy]), img.shape, image.shape)[0]
        assert np.hypot(uv[0] - x0, uv[1] - y0) < 0.02, (level, uv)
        if level >= 1:
            assert np.hypot(cx * scales[level] - x0, cy * scales[level] - y0) > 0.25


def test_umax_is_a_symmetric_circle():
    umax = circle_umax(15)
    assert umax[0] == 15 and umax[15] == 3
    # symmetric under transposition: the set {(u, v): |u| <= umax[|v|]} equals its transpose
    inside = np.array([[abs(u) <= umax[abs(v)] for u in range(-15, 16)] for v in range(-15, 16)])
    assert np.array_equal(inside, inside.T)


def test_ic_angle_points_to_the_bright_side():
    img = np.zeros((64, 64), np.uint8)
    img[:, 40:] = 200  # bright to the right of the centre -> angle ~0
    img2 = np.zeros((64, 64), np.uint8)
    img2[40:, :] = 200  # bright below (v down) -> angle ~90
    a = ic_angles(img, np.array([32]), np.array([32]))
    b = ic_angles(img2, np.array([32]), np.array([32]))
    assert abs(a[0]) < 1e-6 or abs(a[0] - 360) < 1e-6
    assert abs(b[0] - 90) < 1e-6


@pytest.fixture(scope="module")
def extracted():
    img = texture()
    ex = ORBExtractor(2000, 1.2, 8, 20, 7)
    return img, ex, ex.extract(img)


def test_extract_counts_levels_and_borders(extracted):
    img, ex, kp = extracted
    assert abs(len(kp) - 2000) <= 50
    counts = np.bincount(kp.octave, minlength=8)
    assert np.all(np.abs(counts - ex.features_per_level) <= np.maximum(4, 0.05 * ex.features_per_level))
    h, w = img.shape
    for level in range(8):
        lv = kp.uv[kp.octave == level] / ex.scale_factors[level]
        lw, lh = level_sizes(w, h, ex.scale_factors)[level]
        assert lv.min() >= EDGE_THRESHOLD - 1e-9 and lv[:, 0].max() < lw - EDGE_THRESHOLD + 1e-9
        assert lv[:, 1].max() < lh - EDGE_THRESHOLD + 1e-9
    assert kp.desc.shape == (len(kp), 32) and kp.desc.dtype == np.uint8
    assert np.all((kp.angle >= 0) & (kp.angle < 360))
    assert np.allclose(kp.size, np.floor(31 * ex.scale_factors[kp.octave]))
    # no duplicated positions within a level
    key = kp.octave * 10**8 + np.rint(kp.uv[:, 1] / ex.scale_factors[kp.octave]) * 10**4 + np.rint(kp.uv[:, 0] / ex.scale_factors[kp.octave])
    assert len(np.unique(key)) == len(kp)


def test_level0_keypoints_are_spread(extracted):
    img, ex, kp = extracted
    l0 = kp.uv[kp.octave == 0]
    occupied, _, _ = np.histogram2d(l0[:, 0], l0[:, 1], bins=(12, 4), range=((19, 1207), (19, 351)))
    assert np.count_nonzero(occupied) == occupied.size  # every one of 48 regions has features
    assert occupied.max() < 4 * occupied.mean()


def test_descriptors_are_opencv_rbrief_with_our_angles(extracted):
    img, ex, kp = extracted
    s = np.flatnonzero(kp.octave == 0)[:200]
    engine = cv2.ORB_create(1, 1.2, 1, 19, 0, 2, cv2.ORB_FAST_SCORE, 31, 20)
    kps = [cv2.KeyPoint(float(u), float(v), 31, float(a)) for (u, v), a in zip(kp.uv[s], kp.angle[s])]
    out, desc = engine.compute(img, kps)
    assert len(out) == len(s) and np.array_equal(desc, kp.desc[s])
    turned = [cv2.KeyPoint(float(u), float(v), 31, float((a + 90) % 360)) for (u, v), a in zip(kp.uv[s], kp.angle[s])]
    _, desc_turned = engine.compute(img, turned)
    assert np.median(hamming_pairs(desc_turned, kp.desc[s])) > 60  # the angle really steers the pattern


@pytest.mark.parametrize("angle, scale", [(90.0, 1.0), (35.0, 1.0), (0.0, 1.2), (20.0, 0.85)])
def test_keypoints_and_descriptors_survive_rotation_and_scale(angle, scale):
    img = texture(480, 480, seed=3)
    H = similarity(angle, scale, (240, 240))
    img2 = warp(img, H)
    ex = ORBExtractor(1000, 1.2, 8, 20, 7)
    k1, k2 = ex.extract(img), ex.extract(img2)
    idx, _ = match_by_descriptors(k1.desc, k2.desc, th=64, nn_ratio=0.8, angle_a=k1.angle, angle_b=k2.angle)
    ok = np.flatnonzero(idx >= 0)
    assert len(ok) > 150
    err = np.linalg.norm(apply_h(H, k1.uv[ok]) - k2.uv[idx[ok]], axis=1)
    good = err < 2.0 * ex.scale_factors[k1.octave[ok]] * max(scale, 1)
    assert good.mean() > 0.9
    # getRotationMatrix2D turns the image content by -angle in our (v down) angle convention
    rot = (k1.angle[ok][good] - k2.angle[idx[ok]][good] - angle) % 360
    rot = np.minimum(rot, 360 - rot)
    assert np.median(rot) < 5.0


def test_extract_rejects_bad_images():
    ex = ORBExtractor(500)
    with pytest.raises(FeatureError, match="uint8"):
        ex.extract(np.zeros((100, 100), np.float32))
    with pytest.raises(FeatureError, match="2-D"):
        ex.extract(np.zeros((100, 100, 3), np.uint8))
    with pytest.raises(FeatureError):
        ORBExtractor(500, ini_th_fast=5, min_th_fast=7)


def test_flat_and_tiny_images_give_no_keypoints():
    ex = ORBExtractor(500)
    assert len(ex.extract(np.full((200, 300), 128, np.uint8))) == 0
    assert len(ex.extract(np.zeros((30, 30), np.uint8))) == 0
