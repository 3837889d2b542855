"""Image size limits read from encoded headers (PNG IHDR, JPEG SOFn, BMP, PNM) before decoding, and
where they are applied: dataset files (read_gray) and wire frames (frame_from_proto)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from image_bombs import png_bomb, rss_mb

from hetslam.errors import FrameError
from hetslam.io.datasets import read_gray
from hetslam.io.image_limits import (
    ImageHeaderError,
    ImageLimits,
    ImageTooLargeError,
    check_encoded_image,
    image_size,
)
from hetslam.transport import slam_messages as sm
from hetslam.transport.errors import FrameTooLargeError, MalformedMessageError


@pytest.fixture(scope="module")
def bomb() -> bytes:
    return png_bomb(20000, 20000)


GRAY, BGR = (37, 53), (480, 640, 3)


@pytest.mark.parametrize("ext, shape", [(".png", GRAY), (".png", BGR), (".jpg", GRAY), (".jpg", BGR), (".bmp", GRAY),
                                        (".bmp", BGR), (".pgm", GRAY), (".ppm", BGR)])  # fmt: skip
def test_header_sizes_match_what_opencv_decodes(ext, shape):
    img = np.random.default_rng(0).integers(0, 256, shape, dtype=np.uint8)
    ok, buf = cv2.imencode(ext, img)
    assert ok
    data = buf.tobytes()
    dec = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    assert image_size(data) == (dec.shape[1], dec.shape[0])
    assert check_encoded_image(data, ImageLimits(len(data), shape[0] * shape[1])) == (shape[1], shape[0])
    with pytest.raises(ImageTooLargeError, match="max_frame_pixels"):
        check_encoded_image(data, ImageLimits(len(data), shape[0] * shape[1] - 1))
    with pytest.raises(ImageTooLargeError, match="max_frame_bytes"):
        check_encoded_image(data, ImageLimits(len(data) - 1, 10**9))


def test_jpeg_size_after_a_large_exif_segment():
    ok, buf = cv2.imencode(".jpg", np.zeros((30, 70), np.uint8))
    data = buf.tobytes()
    app1 = b"\xff\xe1" + (65535).to_bytes(2, "big") + b"\x00" * 65533  # an APP1 segment of 64 KB before the SOF
    padded = data[:2] + app1 + app1 + data[2:]
    assert image_size(padded) == (70, 30)


@pytest.mark.parametrize("data", [b"\x89PNG\r\n\x1a\n\x00\x00", b"\xff\xd8\xff\xd9", b"\xff\xd8\x00\x00\x00\x00", b"P5 12"])
def test_truncated_headers_are_named_errors(data):
    with pytest.raises(ImageHeaderError):
        check_encoded_image(data)


def test_unknown_formats_pass_on_size_or_are_refused_when_a_header_is_required():
    assert check_encoded_image(b"II*\x00" + b"\x00" * 100) is None  # TIFF: bounded by bytes only
    with pytest.raises(ImageHeaderError, match="not a PNG"):
        check_encoded_image(b"II*\x00" + b"\x00" * 100, require_header=True)


def test_png_bomb_is_refused_from_its_header_without_allocating(bomb):
    assert 350_000 < len(bomb) < 420_000  # small on the wire ...
    assert image_size(bomb) == (20000, 20000)  # ... 400 Mpx decoded
    rss0, peak0 = rss_mb(__import__("os").getpid())
    with pytest.raises(ImageTooLargeError, match="20000x20000"):
        check_encoded_image(bomb)
    msg = sm.frame_to_proto("r", 3, 0.3, np.zeros((8, 8), np.uint8))
    msg.image.data = bomb
    msg.image.width = msg.image.height = 0
    with pytest.raises(FrameTooLargeError, match="frame 3 of run 'r'.*20000x20000") as err:
        sm.frame_from_proto(msg)
    assert err.value.code == "TOO_LARGE"
    _, peak1 = rss_mb(__import__("os").getpid())
    assert peak1 - peak0 < 50, (peak0, peak1)  # the 400 MB image was never allocated


def test_wire_frames_within_limits_decode_and_raw_claims_are_checked():
    img = np.random.default_rng(1).integers(0, 256, (48, 64), dtype=np.uint8)
    limits = ImageLimits(10**6, 48 * 64)
    for enc in ("png", "raw"):
        back = sm.frame_from_proto(sm.frame_to_proto("r", 0, 0.0, img, enc), limits)
        assert np.array_equal(back.image, img)
        with pytest.raises(FrameTooLargeError):
            sm.frame_from_proto(sm.frame_to_proto("r", 0, 0.0, img, enc), ImageLimits(10**6, 48 * 64 - 1))
    raw = sm.frame_to_proto("r", 0, 0.0, img, "raw")
    raw.image.width = raw.image.height = 100000  # claims 10^10 pixels
    with pytest.raises(FrameTooLargeError, match="100000x100000"):
        sm.frame_from_proto(raw)
    png = sm.frame_to_proto("r", 0, 0.0, img, "png")
    png.image.data = b"not a png at all"
    with pytest.raises(MalformedMessageError, match="PNG data does not decode"):
        sm.frame_from_proto(png)


def test_dataset_reader_refuses_a_bomb_file_and_reads_normal_ones(tmp_path, bomb):
    p = tmp_path / "000000.png"
    p.write_bytes(bomb)
    with pytest.raises(FrameError, match="000000.png.*20000x20000"):
        read_gray(p)
    small = tmp_path / "000001.png"
    cv2.imwrite(str(small), np.full((20, 30), 7, np.uint8))
    assert read_gray(small).shape == (20, 30)
    with pytest.raises(FrameError, match="max_frame_bytes"):
        read_gray(small, ImageLimits(max_bytes=10))
