"""ORB-SLAM2 settings files: shipped files load with their published values; bad files give one clear error."""

from pathlib import Path

import pytest

from hetslam.errors import SettingsError
from hetslam.io.settings import available_settings, find_settings, load_settings

SETTINGS = Path(__file__).resolve().parents[2] / "src" / "hetslam" / "settings"

GOOD = """%YAML:1.0
Camera.fx: 500.0
Camera.fy: 501.0
Camera.cx: 319.5
Camera.cy: 239.5
Camera.k1: 0.1
Camera.k2: -0.2
Camera.p1: 0.001
Camera.p2: 0.002
Camera.fps: 30.0
Camera.RGB: 1
ORBextractor.nFeatures: 1000
ORBextractor.scaleFactor: 1.2
ORBextractor.nLevels: 8
ORBextractor.iniThFAST: 20
ORBextractor.minThFAST: 7
"""


def write(tmp_path, text, name="settings.yaml"):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    "name, fx, fy, cx, cy, dist, fps, n_features",
    [
        ("KITTI00-02", 718.856, 718.856, 607.1928, 185.2157, (0, 0, 0, 0, 0), 10, 2000),
        ("KITTI03", 721.5377, 721.5377, 609.5593, 172.854, (0, 0, 0, 0, 0), 10, 2000),
        ("KITTI04-12", 707.0912, 707.0912, 601.8873, 183.1104, (0, 0, 0, 0, 0), 10, 2000),
        ("TUM1", 517.306408, 516.469215, 318.643040, 255.313989, (0.262383, -0.953104, -0.005358, 0.002628, 1.163314), 30, 1000),
        ("TUM2", 520.908620, 521.007327, 325.141442, 249.701764, (0.231222, -0.784899, -0.003257, -0.000105, 0.917205), 30, 1000),
        ("TUM3", 535.4, 539.2, 320.1, 247.6, (0, 0, 0, 0, 0), 30, 1000),
        ("EuRoC", 458.654, 457.296, 367.215, 248.375, (-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05, 0), 20, 1000),
    ],
)
def test_shipped_settings_have_published_values(name, fx, fy, cx, cy, dist, fps, n_features):
    s = load_settings(find_settings(name))
    c = s.camera
    assert (c.fx, c.fy, c.cx, c.cy) == pytest.approx((fx, fy, cx, cy))
    assert c.dist == pytest.approx(dist)
    assert c.fps == fps and (c.width, c.height) == (0, 0)
    assert (s.orb.n_features, s.orb.scale_factor, s.orb.n_levels, s.orb.ini_th_fast, s.orb.min_th_fast) == (
        n_features, 1.2, 8, 20, 7)


def test_simulator_settings_match_the_simulator_camera():
    from hetslam.sim import CAMERA

    c = load_settings(find_settings("Simulator")).camera
    assert (c.fx, c.fy, c.cx, c.cy, c.width, c.height, c.fps) == (
        CAMERA.fx, CAMERA.fy, CAMERA.cx, CAMERA.cy, CAMERA.width, CAMERA.height, CAMERA.fps)
    assert not c.distorted


def test_find_settings_accepts_names_files_and_lists_known_on_error(tmp_path):
    assert find_settings("TUM1.yaml") == find_settings("TUM1") == SETTINGS / "TUM1.yaml"
    p = write(tmp_path, GOOD)
    assert find_settings(p) == p
    assert {"KITTI04-12", "TUM1", "EuRoC", "Simulator"} <= set(available_settings())
    with pytest.raises(SettingsError, match="KITTI99: no such settings file; shipped settings: .*KITTI04-12"):
        find_settings("KITTI99")


def test_settings_dir_env_is_searched_before_the_shipped_files(tmp_path, monkeypatch):
    from hetslam.io.settings import SETTINGS_DIR_ENV, shipped_settings_dir

    assert shipped_settings_dir() == SETTINGS  # package data, through importlib.resources
    own = write(tmp_path, GOOD.replace("500.0", "612.5"), name="TUM1.yaml")
    write(tmp_path, GOOD, name="Mine.yaml")
    monkeypatch.setenv(SETTINGS_DIR_ENV, str(tmp_path))
    assert find_settings("TUM1") == own and load_settings(find_settings("TUM1")).camera.fx == 612.5
    assert find_settings("KITTI04-12") == SETTINGS / "KITTI04-12.yaml"  # the rest still from the package
    assert "Mine" in available_settings()


def test_good_file_and_image_size_copy(tmp_path):
    s = load_settings(write(tmp_path, GOOD))
    assert s.camera.dist == (0.1, -0.2, 0.001, 0.002, 0.0)  # k3 optional
    assert s.camera.rgb and s.camera.distorted
    bounds0 = s.with_image_size(640, 480).camera.image_bounds()
    s2 = s.with_image_size(1280, 960)
    assert (s2.camera.width, s2.camera.height) == (1280, 960) and s.camera.width == 0
    assert s2.camera.image_bounds() != bounds0  # the bounds cache is not shared between copies
    with pytest.raises(SettingsError, match="image size must be positive"):
        s.with_image_size(0, 480)


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda t: t.replace("Camera.fx: 500.0\n", ""), r"settings.yaml: Camera.fx: missing$"),
        (lambda t: t.replace("Camera.fy: 501.0", "Camera.fy: abc"), r"Camera.fy: expected a number, got 'abc'"),
        (lambda t: t.replace("Camera.fx: 500.0", "Camera.fx: -5"), r"Camera.fx: must be > 0, got -5"),
        (lambda t: t.replace("scaleFactor: 1.2", "scaleFactor: 1.0"), r"ORBextractor.scaleFactor: must be > 1, got 1"),
        (lambda t: t.replace("nLevels: 8", "nLevels: 0"), r"ORBextractor.nLevels: must be in \[1, 32\], got 0"),
        (lambda t: t.replace("nFeatures: 1000", "nFeatures: 999.5"), r"nFeatures: expected an integer, got 999.5"),
        (lambda t: t.replace("Camera.RGB: 1", "Camera.RGB: 2"), r"Camera.RGB: expected 0 or 1, got 2"),
        (lambda t: t.replace("minThFAST: 7", "minThFAST: 30"), r"minThFAST: must be <= iniThFAST \(20\), got 30"),
        (lambda t: t.replace("Camera.k1: 0.1", "Camera.k1: [1, 2]"), r"Camera.k1: expected a number, got a sequence"),
        (lambda t: t.replace("%YAML:1.0\n", ""), r"line 1: expected the OpenCV FileStorage header '%YAML:1.0', got 'Camera.fx: 500.0'"),
        (lambda t: t.replace("%YAML:1.0", "%YAML 1.2\n---"), r"expected the OpenCV FileStorage header"),
        (lambda t: t + "Viewer.x: [1, \n", r"settings.yaml: not a valid OpenCV FileStorage YAML file"),
    ],
)
def test_bad_fields_name_file_field_and_problem(tmp_path, edit, message):
    with pytest.raises(SettingsError, match=message):
        load_settings(write(tmp_path, edit(GOOD)))


def test_missing_file_and_folder(tmp_path):
    with pytest.raises(SettingsError, match="nope.yaml: settings file not found"):
        load_settings(tmp_path / "nope.yaml")
    with pytest.raises(SettingsError, match="is a folder"):
        load_settings(tmp_path)
