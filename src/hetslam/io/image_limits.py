"""Size limits for images, checked on the encoded bytes before anything is decoded.

A compressed image says its size in its header: a 389 KB PNG can decode to 20000x20000 (400 MB of
pixels, more while OpenCV decodes). `image_size(data)` reads that header — PNG IHDR, JPEG SOFn, BMP,
PGM/PPM — without decoding, and `check_encoded_image` refuses bytes over `max_bytes` or a header over
`max_pixels`, so the allocation never happens. Formats whose header is not read here (TIFF, WebP)
are bounded by their byte size only; a caller that must bound them too refuses them
(`require_header=True`).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from hetslam.errors import HetslamError

DEFAULT_MAX_BYTES = 24 * 1024 * 1024  # a raw 4K BGR frame (3840x2160x3 = 24.9 MB) fits; under the router's 32 MiB
DEFAULT_MAX_PIXELS = 25_000_000  # 5000x5000; 4K UHD is 8.3 Mpx

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# JPEG start-of-frame markers carrying the size: SOF0-3, 5-7, 9-11, 13-15 (not DHT C4, JPG C8, DAC CC)
_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}
_JPEG_STANDALONE = {0x01, *range(0xD0, 0xD8)}  # TEM, RSTn: markers without a length


class ImageTooLargeError(HetslamError):
    """An encoded image is over the byte limit, or its header says more pixels than allowed."""

    code = "TOO_LARGE"  # the wire's name for it (transport.errors.WireError.code)


class ImageHeaderError(HetslamError):
    """An encoded image's header is truncated or inconsistent (it would not decode either)."""

    code = "MALFORMED"


@dataclass(frozen=True)
class ImageLimits:
    max_bytes: int = DEFAULT_MAX_BYTES
    max_pixels: int = DEFAULT_MAX_PIXELS

    def __post_init__(self) -> None:
        if self.max_bytes < 1 or self.max_pixels < 1:
            raise ValueError(f"image limits must be positive, got max_bytes {self.max_bytes}, max_pixels {self.max_pixels}")


DEFAULT_LIMITS = ImageLimits()


def _png_size(data: bytes, name: str) -> tuple[int, int]:
    # signature, then the first chunk must be IHDR: length 13, "IHDR", width, height (big-endian)
    if len(data) < 24 or data[12:16] != b"IHDR":
        raise ImageHeaderError(f"{name}: PNG without an IHDR chunk first ({len(data)} bytes)")
    w, h = struct.unpack(">II", data[16:24])
    return w, h


def _jpeg_size(data: bytes, name: str) -> tuple[int, int]:
    i, n = 2, len(data)
    while i + 4 <= n:
        if data[i] != 0xFF:
            raise ImageHeaderError(f"{name}: JPEG marker expected at byte {i}, got 0x{data[i]:02x}")
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte before a marker
            i += 1
            continue
        if marker in _JPEG_STANDALONE:
            i += 2
            continue
        if marker in (0xD9, 0xDA):  # EOI or start of scan before any SOF: no size to read
            break
        (length,) = struct.unpack(">H", data[i + 2 : i + 4])
        if length < 2:
            raise ImageHeaderError(f"{name}: JPEG segment 0x{marker:02x} at byte {i} has length {length}")
        if marker in _JPEG_SOF:
            if i + 9 > n:
                break
            h, w = struct.unpack(">HH", data[i + 5 : i + 9])
            return w, h
        i += 2 + length
    raise ImageHeaderError(f"{name}: JPEG without a start-of-frame (SOFn) header in its {n} bytes")


def _bmp_size(data: bytes, name: str) -> tuple[int, int]:
    if len(data) < 26:
        raise ImageHeaderError(f"{name}: BMP header truncated ({len(data)} bytes)")
    (hdr,) = struct.unpack("<I", data[14:18])
    if hdr == 12:  # OS/2 BITMAPCOREHEADER: 16-bit sizes
        w, h = struct.unpack("<HH", data[18:22])
        return w, h
    w, h = struct.unpack("<ii", data[18:26])
    return abs(w), abs(h)  # a negative height is a top-down bitmap


def _pnm_size(data: bytes, name: str) -> tuple[int, int]:
    # P1-P6: magic, then width and height as ASCII integers, with whitespace and # comments between
    fields: list[int] = []
    i, n = 2, min(len(data), 4096)
    while len(fields) < 2 and i < n:
        c = data[i : i + 1]
        if c == b"#":
            while i < n and data[i : i + 1] not in (b"\n", b"\r"):
                i += 1
        elif c.isspace():
            i += 1
        elif c.isdigit():
            j = i
            while j < n and data[j : j + 1].isdigit():
                j += 1
            fields.append(int(data[i:j]))
            i = j
        else:
            break
    if len(fields) < 2:
        raise ImageHeaderError(f"{name}: PNM header without width and height")
    return fields[0], fields[1]


def image_size(data: bytes | bytearray | memoryview, name: str = "image") -> tuple[int, int] | None:
    """(width, height) from an encoded image's header, without decoding; None for a format whose
    header this module does not read. ImageHeaderError for a header that is cut short or wrong."""
    head = bytes(data[:65536])  # JPEG's SOF follows the EXIF/ICC segments, usually in the first KBs
    if head.startswith(PNG_SIGNATURE):
        return _png_size(head, name)
    if head.startswith(b"\xff\xd8"):
        return _jpeg_size(head if len(data) <= len(head) else bytes(data), name)  # SOF may follow a large EXIF
    if head.startswith(b"BM"):
        return _bmp_size(head, name)
    if len(head) >= 2 and head[0:1] == b"P" and head[1:2] in b"123456":
        return _pnm_size(head, name)
    return None


def check_pixels(width: int, height: int, limits: ImageLimits, name: str) -> None:
    if width <= 0 or height <= 0:
        raise ImageHeaderError(f"{name}: image size {width}x{height} in its header")
    if width * height > limits.max_pixels:
        raise ImageTooLargeError(f"{name}: {width}x{height} = {width * height} pixels, over the limit of "
                                 f"{limits.max_pixels} (max_frame_pixels)")  # fmt: skip


def check_byte_size(n: int, limits: ImageLimits, name: str) -> None:
    if n > limits.max_bytes:
        raise ImageTooLargeError(f"{name}: {n} bytes, over the limit of {limits.max_bytes} (max_frame_bytes)")


def check_encoded_image(data, limits: ImageLimits = DEFAULT_LIMITS, name: str = "image",
                        require_header: bool = False) -> tuple[int, int] | None:  # fmt: skip
    """Refuse `data` (encoded image bytes) over the byte limit or whose header says more pixels than
    the limit, before any decoding. -> (width, height) from the header, or None when the format's
    header is not read here (refused instead with require_header)."""
    check_byte_size(len(data), limits, name)
    size = image_size(data, name)
    if size is None:
        if require_header:
            raise ImageHeaderError(f"{name}: not a PNG, JPEG, BMP or PNM image (no header to check the size)")
        return None
    check_pixels(size[0], size[1], limits, name)
    return size
