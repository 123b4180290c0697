"""gemnav_model.images: crop boxes, reduced-scale JPEG decoding, flip, channel order, errors."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from gemnav_model.errors import GemNavModelError
from gemnav_model.images import (
    CROP_MODES,
    CropMode,
    _reduction,
    crop_box,
    jpeg_size,
    load_view,
    prepare_view,
)

# The typed twin of CROP_MODES, so that parametrized modes type-check as CropMode.
MODES: tuple[CropMode, ...] = ("stretch", "top", "center")


def test_crop_modes_constant() -> None:
    assert MODES == CROP_MODES


def _scene_bgr(width: int, height: int, seed: int) -> np.ndarray:
    """Smooth gradients, a few solid shapes and mild noise: photo-like, not a flat test card."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    img = np.stack(
        [255 * xx / width, 255 * yy / height, 128 + 100 * np.sin(xx / 37.0 + yy / 53.0)], axis=-1
    )
    img += rng.normal(0.0, 4.0, img.shape)
    img = img.clip(0, 255).astype(np.uint8)
    for _ in range(6):
        cx, cy = int(rng.integers(0, width)), int(rng.integers(0, height))
        color = tuple(int(c) for c in rng.integers(0, 256, 3))
        cv2.circle(img, (cx, cy), int(rng.integers(8, height // 3)), color, -1)
    return img


def _write_jpeg(path: Path, img_bgr: np.ndarray, quality: int = 92) -> Path:
    ok, buf = cv2.imencode(".jpg", img_bgr, [cv2.IMWRITE_JPEG_QUALITY, quality])
    assert ok
    path.write_bytes(buf.tobytes())
    return path


# --- crop boxes -------------------------------------------------------------------------------


# Worked by hand from the appendix definitions (see crop_box's docstring for the row convention).
@pytest.mark.parametrize(
    ("width", "height", "crop", "box"),
    [
        (1280, 720, "stretch", (0, 0, 1280, 720)),
        (1280, 720, "top", (460, 360, 820, 720)),
        (1280, 720, "center", (280, 0, 1000, 720)),
        (1280, 1024, "stretch", (0, 0, 1280, 1024)),
        (1280, 1024, "top", (384, 512, 896, 1024)),
        (1280, 1024, "center", (128, 0, 1152, 1024)),
        (500, 500, "stretch", (0, 0, 500, 500)),
        (500, 500, "top", (125, 250, 375, 500)),
        (500, 500, "center", (0, 0, 500, 500)),
        (720, 1280, "stretch", (0, 0, 720, 1280)),
        (720, 1280, "top", (40, 640, 680, 1280)),
        (720, 1280, "center", (0, 280, 720, 1000)),
        # Bottom band taller than wide: the square is centred inside the band.
        (300, 1000, "top", (0, 600, 300, 900)),
        # Odd height: the bottom band is rows height//2 .. height (the larger half).
        (101, 51, "top", (37, 25, 63, 51)),
    ],
)
def test_crop_box_known_sizes(
    width: int, height: int, crop: CropMode, box: tuple[int, ...]
) -> None:
    assert crop_box(width, height, crop) == box


@pytest.mark.parametrize("crop", MODES)
def test_crop_box_properties(crop: CropMode) -> None:
    rng = np.random.default_rng(3)
    for width, height in rng.integers(1, 3000, size=(200, 2)):
        x0, y0, x1, y1 = crop_box(int(width), int(height), crop)
        assert 0 <= x0 < x1 <= width and 0 <= y0 < y1 <= height
        if crop == "stretch":
            continue
        assert x1 - x0 == y1 - y0  # square
        assert abs((x0 + x1) - width) <= 1  # centred horizontally
        if crop == "top":
            assert y0 >= height // 2 and y1 <= height
            assert y1 - y0 == min(width, height - height // 2)
        else:
            assert x1 - x0 == min(width, height)


def test_crop_mode_errors() -> None:
    with pytest.raises(ValueError, match="crop mode must be one of"):
        crop_box(10, 10, "bottom")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="positive"):
        crop_box(0, 10, "stretch")


# --- reduced decoding -------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("width", "height", "crop", "factor"),
    [
        (1280, 720, "stretch", 2),  # 720 / 2 = 360 >= 224 > 720 / 4
        (1280, 720, "top", 1),  # 360-pixel box: 180 < 224 at 1/2
        (1280, 720, "center", 2),
        (1280, 1024, "stretch", 4),  # 1024 / 4 = 256 >= 224
        (1280, 1024, "top", 2),  # 512-pixel box
        (1280, 1024, "center", 4),
        (3840, 2160, "stretch", 8),  # 2160 / 8 = 270
    ],
)
def test_reduction_factor(width: int, height: int, crop: CropMode, factor: int) -> None:
    assert _reduction(crop_box(width, height, crop), 224)[0] == factor


def test_header_size_matches_decode(tmp_path: Path) -> None:
    img = _scene_bgr(333, 187, seed=1)
    path = _write_jpeg(tmp_path / "a.jpg", img)
    assert jpeg_size(path.read_bytes(), path) == (333, 187)
    ok, progressive = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])
    assert ok and jpeg_size(progressive.tobytes(), path) == (333, 187)


# 512x288 at size 64: stretch and center decode at 1/4, top at 1/2. Width 500 puts the centre
# box at x0 = 106, off the 1/4 grid; width 501 also makes the stretch box 125.25 reduced pixels
# wide: both take the sub-pixel crop. (Rounding such boxes to the grid instead gives ~2 levels;
# a one-reduced-pixel misplacement gives 3-5.)
@pytest.mark.parametrize("width", [512, 500, 501])
@pytest.mark.parametrize("crop", MODES)
def test_reduced_decode_close_to_full_decode(tmp_path: Path, crop: CropMode, width: int) -> None:
    img = _scene_bgr(width, 288, seed=7)
    path = _write_jpeg(tmp_path / "f.jpg", img)
    assert _reduction(crop_box(width, 288, crop), 64)[0] > 1
    fast = load_view(path, crop=crop, size=64)
    decoded = cv2.imdecode(np.fromfile(path, np.uint8), cv2.IMREAD_COLOR)
    assert decoded is not None
    full = prepare_view(decoded, crop=crop, size=64)
    mad = np.abs(fast.astype(np.int16) - full.astype(np.int16)).mean()
    assert mad < 1.5, f"{crop}: mean abs diff {mad:.2f} levels"


def test_unreduced_decode_equals_prepare_view(tmp_path: Path) -> None:
    img = _scene_bgr(128, 72, seed=2)
    path = _write_jpeg(tmp_path / "u.jpg", img)
    decoded = cv2.imdecode(np.fromfile(path, np.uint8), cv2.IMREAD_COLOR)
    assert decoded is not None
    for crop in MODES:
        assert _reduction(crop_box(128, 72, crop), 64)[0] == 1
        np.testing.assert_array_equal(
            load_view(path, crop=crop, size=64),
            prepare_view(decoded, crop=crop, size=64),
        )


# --- flip, shape, channel order ----------------------------------------------------------------


@pytest.mark.parametrize("crop", MODES)
def test_flip_is_exact_mirror(tmp_path: Path, crop: CropMode) -> None:
    path = _write_jpeg(tmp_path / "m.jpg", _scene_bgr(301, 173, seed=4))
    plain = load_view(path, crop=crop, size=48)
    flipped = load_view(path, crop=crop, flip=True, size=48)
    np.testing.assert_array_equal(flipped, plain[:, ::-1])
    assert not np.array_equal(flipped, plain)
    mem = _scene_bgr(301, 173, seed=4)
    np.testing.assert_array_equal(
        prepare_view(mem, crop=crop, flip=True, size=48),
        prepare_view(mem, crop=crop, size=48)[:, ::-1],
    )


def _red_left_blue_right_bgr(width: int, height: int) -> np.ndarray:
    img = np.zeros((height, width, 3), np.uint8)
    img[:, : width // 2] = (0, 0, 255)  # BGR red
    img[:, width // 2 :] = (255, 0, 0)  # BGR blue
    return img


@pytest.mark.parametrize("crop", MODES)
def test_output_is_rgb_uint8_square(tmp_path: Path, crop: CropMode) -> None:
    path = _write_jpeg(tmp_path / "rb.jpg", _red_left_blue_right_bgr(640, 360))
    for flip in (False, True):
        out = load_view(path, crop=crop, flip=flip, size=32)
        assert out.shape == (32, 32, 3) and out.dtype == np.uint8 and out.flags.c_contiguous
        red_side, blue_side = (out[:, 27:], out[:, :5]) if flip else (out[:, :5], out[:, 27:])
        assert red_side[..., 0].min() > 200 and red_side[..., 2].max() < 60
        assert blue_side[..., 2].min() > 200 and blue_side[..., 0].max() < 60


def test_prepare_view_channel_order_flag() -> None:
    bgr = _red_left_blue_right_bgr(200, 100)
    from_bgr = prepare_view(bgr, crop="center", size=16)
    from_rgb = prepare_view(bgr[..., ::-1].copy(), crop="center", size=16, bgr=False)
    np.testing.assert_array_equal(from_bgr, from_rgb)
    np.testing.assert_array_equal(from_bgr[:, 0], np.tile([255, 0, 0], (16, 1)))


# --- errors -----------------------------------------------------------------------------------


def test_load_view_bad_files(tmp_path: Path) -> None:
    good = _write_jpeg(tmp_path / "good.jpg", _scene_bgr(64, 48, seed=5)).read_bytes()
    ok, png = cv2.imencode(".png", _scene_bgr(64, 48, seed=5))
    assert ok
    cases = {
        "text.jpg": b"not an image at all",
        "empty.jpg": b"",
        "image.png": png.tobytes(),
        "truncated.jpg": good[: len(good) // 2],
        "header_only.jpg": good[:40],
    }
    for name, data in cases.items():
        path = tmp_path / name
        path.write_bytes(data)
        with pytest.raises(GemNavModelError, match="not a complete JPEG") as info:
            load_view(path)
        assert name in str(info.value)
    with pytest.raises(GemNavModelError, match=r"missing\.jpg"):
        load_view(tmp_path / "missing.jpg")


def test_prepare_view_rejects_wrong_images() -> None:
    ok_img = np.zeros((20, 30, 3), np.uint8)
    with pytest.raises(ValueError, match=r"HxWx3.*\(20, 30\)"):
        prepare_view(ok_img[..., 0])
    with pytest.raises(ValueError, match=r"HxWx3.*\(20, 30, 4\)"):
        prepare_view(np.zeros((20, 30, 4), np.uint8))
    with pytest.raises(ValueError, match=r"uint8.*float32"):
        prepare_view(ok_img.astype(np.float32))
    with pytest.raises(ValueError, match="size must be a positive int"):
        prepare_view(ok_img, size=0)
    with pytest.raises(ValueError, match="crop mode"):
        prepare_view(ok_img, crop="left")  # type: ignore[arg-type]
