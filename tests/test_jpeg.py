"""JPEG header facts without decoding, and the one-time encode of raw images."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from gemnav_data.jpeg import JpegError, encode_raw, is_complete_jpeg, jpeg_info


def _jpeg(w: int, h: int, progressive: bool = False) -> bytes:
    img = np.random.default_rng(w * h).integers(0, 255, (h, w, 3), dtype=np.uint8)
    params = [cv2.IMWRITE_JPEG_PROGRESSIVE, 1] if progressive else []
    return cv2.imencode(".jpg", img, params)[1].tobytes()


@pytest.mark.parametrize(
    ("w", "h", "progressive"),
    [(32, 24, False), (17, 9, False), (1280, 720, False), (640, 480, True)],
)
def test_size_from_header(w: int, h: int, progressive: bool) -> None:
    data = _jpeg(w, h, progressive)
    info = jpeg_info(data)
    assert (info.width, info.height) == (w, h)
    assert jpeg_info(memoryview(data)) == info


def test_trailing_padding_is_tolerated() -> None:
    assert jpeg_info(_jpeg(32, 24) + b"\x00" * 16).width == 32


@pytest.mark.parametrize(
    ("data", "why"),
    [
        (b"", "SOI"),
        (
            b"\x00\x01\x02\x03\x04\x05\x06\x07\x08\x09",
            "SOI",
        ),  # the rosbags-rs fixture's 10-byte stub
        (b"\xff\xd8\xff\xd9", "start-of-frame"),
        (cv2.imencode(".png", np.zeros((4, 4, 3), np.uint8))[1].tobytes(), "SOI"),
    ],
)
def test_not_a_jpeg(data: bytes, why: str) -> None:
    with pytest.raises(JpegError, match=why):
        jpeg_info(data)
    assert not is_complete_jpeg(data)


def test_truncated_jpeg() -> None:
    data = _jpeg(64, 48)
    with pytest.raises(JpegError, match="truncated"):
        jpeg_info(data[: len(data) // 2])


@pytest.mark.parametrize(
    ("encoding", "channels"), [("bgr8", 3), ("rgb8", 3), ("mono8", 1), ("bgra8", 4), ("rgba8", 4)]
)
def test_encode_raw_colours(encoding: str, channels: int) -> None:
    bgr = (200, 120, 30)  # a solid colour, so JPEG loss is small and the channel order shows
    pix = {
        "bgr8": bgr,
        "rgb8": bgr[::-1],
        "mono8": (90,),
        "bgra8": (*bgr, 255),
        "rgba8": (*bgr[::-1], 255),
    }
    w, h = 16, 8
    step = w * channels + 5  # padded rows: step is honoured
    flat = np.zeros(step * h, np.uint8)
    rows = flat.reshape(h, step)
    rows[:, : w * channels] = np.tile(np.array(pix[encoding], np.uint8), w)
    out = cv2.imdecode(
        np.frombuffer(encode_raw(flat.tobytes(), w, h, encoding, step), np.uint8),
        cv2.IMREAD_UNCHANGED,
    )
    assert out.shape[:2] == (h, w)
    expect = np.array((90,) if channels == 1 else bgr, float)
    assert np.abs(out.reshape(h, w, -1).mean(axis=(0, 1)) - expect).max() < 4


def test_encode_raw_refuses_bad_input() -> None:
    with pytest.raises(JpegError, match="needs"):
        encode_raw(b"\x00" * 30, 640, 480, "rgb8", 1920)  # the rosbags-rs raw Image stub
    with pytest.raises(JpegError, match="not supported"):
        encode_raw(b"\x00" * 8, 2, 2, "bayer_rggb16", 4)
