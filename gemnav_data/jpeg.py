"""JPEG facts without decoding, and the one-time encode of raw images.

Compressed payloads are stored byte for byte, so extraction only needs to know that a payload
is a whole JPEG and how large it is: ``jpeg_info`` walks the marker segments up to the first
start-of-frame (a few dozen bytes) and checks the end-of-image marker. Raw ``sensor_msgs/Image``
payloads are encoded to JPEG once, by ``encode_raw``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SOI = b"\xff\xd8"
EOI = b"\xff\xd9"
# Start-of-frame markers (baseline, progressive, lossless, ...); C4 (DHT), C8 (JPG) and
# CC (DAC) share the range but are not frames.
_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
# Markers with no length field after them.
_STANDALONE = frozenset([0x01, *range(0xD0, 0xD8)])
_SOS = 0xDA
# Encoders may pad after EOI (some cameras emit whole DMA pages); tolerate this much.
_MAX_TRAILING_PAD = 64

JPEG_QUALITY = 95
# No camera frame is this large; a bigger payload or image file is refused unread.
MAX_IMAGE_BYTES = 64 * 1024 * 1024
# Huffman-coded frames (sequential, progressive, lossless): every 8x8 block of the full-size
# component costs at least one bit (its DC code), so fewer bytes than blocks / 8 cannot be a
# whole image: such a header lies (a 60000x60000 "image" in 700 bytes decodes as flat grey).
# Arithmetic-coded frames (C9-CB, CD-CF) have no such floor and are bounded by size alone.
_HUFFMAN_SOF = frozenset([0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7])


class JpegError(ValueError):
    """The bytes are not a complete JPEG; the message says what was wrong."""


@dataclass(frozen=True)
class JpegInfo:
    width: int
    height: int


def jpeg_info(data: bytes | bytearray | memoryview, max_side_px: int | None = None) -> JpegInfo:
    """Width and height from the SOF header, after checking SOI/EOI; raises JpegError.

    Also raises for a header that cannot be true: a side over ``max_side_px`` (when given), or
    fewer bytes than a Huffman-coded image of that size needs (one bit per 8x8 block).
    """
    buf = memoryview(data).cast("B") if isinstance(data, memoryview) else memoryview(data)
    n = len(buf)
    if n < 4 or buf[:2] != SOI:
        raise JpegError(f"no SOI marker at the start ({n} bytes, starts {bytes(buf[:4]).hex()})")
    tail = bytes(buf[max(0, n - _MAX_TRAILING_PAD - 2) :]).rstrip(b"\x00")
    if not tail.endswith(EOI):
        raise JpegError(f"no EOI marker at the end ({n} bytes): truncated")
    pos = 2
    while pos + 4 <= n:
        if buf[pos] != 0xFF:
            raise JpegError(f"marker expected at byte {pos}, found 0x{buf[pos]:02x}")
        marker = buf[pos + 1]
        if marker == 0xFF:  # fill byte before a marker
            pos += 1
            continue
        if marker in _STANDALONE:
            pos += 2
            continue
        seg_len = (buf[pos + 2] << 8) | buf[pos + 3]
        if marker in _SOF:
            if pos + 9 > n or seg_len < 8:
                raise JpegError(f"start-of-frame segment at byte {pos} is cut short")
            height = (buf[pos + 5] << 8) | buf[pos + 6]
            width = (buf[pos + 7] << 8) | buf[pos + 8]
            if width == 0 or height == 0:
                raise JpegError(f"start-of-frame says {width}x{height}")
            if max_side_px is not None and max(width, height) > max_side_px:
                raise JpegError(f"start-of-frame says {width}x{height}, larger than the "
                                f"{max_side_px} px limit (max_image_side_px of the profile)")
            blocks = -(-width // 8) * -(-height // 8)
            if marker in _HUFFMAN_SOF and n * 8 < blocks:
                raise JpegError(f"start-of-frame says {width}x{height} ({blocks} blocks) but the "
                                f"file has {n} bytes, too few for that size: the header lies")
            return JpegInfo(width=width, height=height)
        if marker == _SOS:
            break
        if seg_len < 2:
            raise JpegError(f"segment 0x{marker:02x} at byte {pos} has length {seg_len}")
        pos += 2 + seg_len
    raise JpegError("no start-of-frame marker before the scan data")


def is_complete_jpeg(data: bytes | bytearray | memoryview) -> bool:
    try:
        jpeg_info(data)
    except JpegError:
        return False
    return True


# encoding -> (channels, cv2 conversion to BGR or None)
_RAW_ENCODINGS: dict[str, tuple[int, int | None]] = {}


def _encodings() -> dict[str, tuple[int, int | None]]:
    if not _RAW_ENCODINGS:
        import cv2

        _RAW_ENCODINGS.update(
            {
                "bgr8": (3, None),
                "rgb8": (3, cv2.COLOR_RGB2BGR),
                "mono8": (1, None),
                "8uc1": (1, None),
                "8uc3": (3, None),
                "bgra8": (4, cv2.COLOR_BGRA2BGR),
                "rgba8": (4, cv2.COLOR_RGBA2BGR),
            }
        )
    return _RAW_ENCODINGS


def encode_raw(
    data: bytes | memoryview | np.ndarray,
    width: int,
    height: int,
    encoding: str,
    step: int,
    quality: int = JPEG_QUALITY,
) -> bytes:
    """Encode one raw image (sensor_msgs/Image fields) to JPEG bytes; raises JpegError."""
    import cv2

    enc = _encodings().get(encoding.lower())
    if enc is None:
        raise JpegError(
            f"raw encoding {encoding!r} not supported; supported: {', '.join(sorted(_encodings()))}"
        )
    channels, conversion = enc
    flat = (
        np.frombuffer(data, dtype=np.uint8)
        if not isinstance(data, np.ndarray)
        else data.reshape(-1)
    )
    row = width * channels
    if width <= 0 or height <= 0 or step < row or flat.size < step * (height - 1) + row:
        raise JpegError(
            f"raw image {width}x{height} {encoding} step {step} needs "
            f"{step * (height - 1) + row} bytes, has {flat.size}"
        )
    rows = np.lib.stride_tricks.as_strided(flat, shape=(height, row), strides=(step, 1))
    img = np.ascontiguousarray(rows).reshape(height, width, channels)
    if conversion is not None:
        img = cv2.cvtColor(img, conversion)
    ok, out = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise JpegError(f"cv2 could not encode a {width}x{height} {encoding} image")
    return out.tobytes()
