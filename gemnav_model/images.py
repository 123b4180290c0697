"""Camera views: JPEG file or in-memory frame -> square RGB uint8 model input.

One pipeline for training (``load_view`` on frame-store JPEG files, ``decode_view`` on JPEG
bytes: one decoder) and deployment (``decode_view`` on a robot's JPEG bytes, ``prepare_view`` on
a raw BGR array from a live camera): crop box in source pixels, resize with ``cv2.INTER_AREA``,
optional left-right mirror, RGB out.

Crop modes (paper, appendix "Crop-mode ablation"):

- ``stretch``: the full frame resized to size x size (all FOV, geometry squashed).
- ``top``: keep the bottom 50% of rows (rows ``height // 2`` .. ``height``), then centre-crop that
  band to a square (geometry kept, upper FOV dropped).
- ``center``: centre-crop a square whose side is the smaller dimension.

Flip is the horizontal mirror of DESIGN.md. It is applied after the resize, so a flipped view is
exactly ``view[:, ::-1]`` of the unflipped one (mirroring before an off-centre crop would not be).

Fast path: libjpeg can decode at 1/2, 1/4 or 1/8 scale (a scaled IDCT; Huffman decoding costs
the same, so 1/2 saves ~25% of the decode of a q90 frame), and the resize then reads a 4x, 16x or
64x smaller image: on a 1280x720 frame the two together are ~1.6x faster than a full decode.
``decode_view`` reads the frame size from the JPEG header and picks the largest factor that keeps
the crop box at least ``size`` pixels on both axes, so the final resize is still a downscale and
the output matches the full-decode output closely.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal, get_args

import cv2
import numpy as np

from gemnav_data.jpeg import JpegError, jpeg_info
from gemnav_model.errors import GemNavModelError

CropMode = Literal["stretch", "top", "center"]
CROP_MODES: tuple[str, ...] = get_args(CropMode)

# Largest first: the first factor whose reduced crop box still covers the target wins.
_REDUCED_FLAGS: tuple[tuple[int, int], ...] = (
    (8, cv2.IMREAD_REDUCED_COLOR_8),
    (4, cv2.IMREAD_REDUCED_COLOR_4),
    (2, cv2.IMREAD_REDUCED_COLOR_2),
    (1, cv2.IMREAD_COLOR),
)
# The header gives the stored (unrotated) size; EXIF rotation would break the box mapping, and
# frame-store JPEGs are camera bytes stored as recorded.
_IGNORE_ORIENTATION = cv2.IMREAD_IGNORE_ORIENTATION


def crop_box(width: int, height: int, crop: CropMode) -> tuple[int, int, int, int]:
    """The crop region ``(x0, y0, x1, y1)`` (half-open, source pixels) of a width x height frame."""
    _check_crop(crop)
    if width < 1 or height < 1:
        raise ValueError(f"crop_box: frame size must be positive, got {width}x{height}")
    if crop == "stretch":
        return 0, 0, width, height
    if crop == "top":
        band_y0 = height // 2
        band_h = height - band_y0
        side = min(width, band_h)
        x0 = (width - side) // 2
        y0 = band_y0 + (band_h - side) // 2
        return x0, y0, x0 + side, y0 + side
    side = min(width, height)
    x0 = (width - side) // 2
    y0 = (height - side) // 2
    return x0, y0, x0 + side, y0 + side


def prepare_view(
    image: np.ndarray,
    *,
    crop: CropMode = "stretch",
    flip: bool = False,
    size: int = 224,
    bgr: bool = True,
) -> np.ndarray:
    """Crop, resize and (optionally) mirror an HxWx3 uint8 frame; returns (size, size, 3) RGB.

    ``bgr`` says the input channel order: True for frames from cv2 (the default), False for RGB.
    """
    _check_crop(crop)
    _check_size(size)
    if not isinstance(image, np.ndarray):
        raise ValueError(f"prepare_view: expected a numpy array, got {type(image).__name__}")
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(
            f"prepare_view: expected an HxWx3 image (3 colour channels), got shape {image.shape}; "
            "convert grayscale/BGRA frames with cv2.cvtColor first"
        )
    if image.dtype != np.uint8:
        raise ValueError(
            f"prepare_view: expected dtype uint8 (0-255), got {image.dtype}; "
            "scale and cast with (img * 255).clip(0, 255).astype(np.uint8) if it is in [0, 1]"
        )
    if image.shape[0] < 1 or image.shape[1] < 1:
        raise ValueError(f"prepare_view: image is empty, shape {image.shape}")
    x0, y0, x1, y1 = crop_box(image.shape[1], image.shape[0], crop)
    return _finish(image[y0:y1, x0:x1], size, flip, bgr)


def load_view(
    path: str | Path,
    *,
    crop: CropMode = "stretch",
    flip: bool = False,
    size: int = 224,
) -> np.ndarray:
    """Read a JPEG file and ``decode_view`` it; returns (size, size, 3) RGB uint8.

    Raises GemNavModelError naming the file when it is missing, not a JPEG, or corrupt.
    """
    _check_crop(crop)
    _check_size(size)
    path = Path(path)
    return decode_view(read_image_file(path), crop=crop, flip=flip, size=size, source=path)


def read_image_file(path: Path, context: str = "") -> bytes:
    """The bytes of an image file; a missing or unreadable one raises, naming the file."""
    try:
        return path.read_bytes()
    except OSError as exc:
        raise GemNavModelError(
            f"{context}{path}: cannot read image file ({exc.strerror or exc}); check the path"
        ) from exc


def decode_view(
    data: bytes,
    *,
    crop: CropMode = "stretch",
    flip: bool = False,
    size: int = 224,
    source: str | Path = "JPEG bytes",
) -> np.ndarray:
    """Decode JPEG bytes and run ``prepare_view``'s pipeline; returns (size, size, 3) RGB uint8.

    The one decoder of training, the evaluator and a policy fed JPEG bytes: it decodes at 1/2,
    1/4 or 1/8 scale when the crop box allows it (see module docstring), so its pixels can
    differ by a level or two from ``prepare_view`` on a full decode of the same file.
    ``source`` names the data in error messages (GemNavModelError: not a JPEG, or corrupt).
    """
    _check_crop(crop)
    _check_size(size)
    width, height = jpeg_size(data, source)
    box = crop_box(width, height, crop)
    factor, flag = _reduction(box, size)
    decoded = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), flag | _IGNORE_ORIENTATION)
    if decoded is None:
        raise GemNavModelError(
            f"{source}: JPEG could not be decoded (header says {width}x{height}, "
            f"{len(data)} bytes); the file is corrupt, re-extract it"
        )
    expected = (-(-height // factor), -(-width // factor))
    if decoded.shape[:2] != expected:
        raise GemNavModelError(
            f"{source}: decoded size {decoded.shape[1]}x{decoded.shape[0]} at 1/{factor} does "
            f"not match the header size {width}x{height}; the file is corrupt, re-extract it"
        )
    return _finish(_reduced_region(decoded, box, factor), size, flip, bgr=True)


def jpeg_size(data: bytes, source: str | Path = "JPEG bytes") -> tuple[int, int]:
    """``(width, height)`` from the JPEG header, without decoding pixels.

    ``jpeg_info`` also checks the end-of-image marker, which catches truncated files (cv2 would
    otherwise decode them into a half-grey image with only a warning on stderr).
    """
    try:
        info = jpeg_info(data)
    except JpegError as exc:
        raise GemNavModelError(
            f"{source}: not a complete JPEG ({exc}); views must be whole JPEG files "
            "(re-extract a frame-store file)"
        ) from exc
    return info.width, info.height


def _reduction(box: tuple[int, int, int, int], size: int) -> tuple[int, int]:
    """Largest decode reduction (factor, cv2 flag) keeping the crop box >= size on both axes."""
    side = min(box[2] - box[0], box[3] - box[1])
    for factor, flag in _REDUCED_FLAGS:
        if side >= factor * size:
            return factor, flag
    return _REDUCED_FLAGS[-1]


def _reduced_region(decoded: np.ndarray, box: tuple[int, int, int, int], factor: int) -> np.ndarray:
    """The crop box of a frame decoded at 1/factor scale.

    Reduced pixel i covers source pixels [i*f, (i+1)*f). A box on that grid is a plain slice;
    one off it (e.g. a centre crop of an odd margin) is resampled at its exact sub-pixel
    position, because rounding it to the grid would shift the view by up to f/2 source pixels.
    """
    x0, y0, x1, y1 = box
    if not (x0 % factor or y0 % factor or x1 % factor or y1 % factor):
        return decoded[y0 // factor : y1 // factor, x0 // factor : x1 // factor]
    patch = (max(1, round((x1 - x0) / factor)), max(1, round((y1 - y0) / factor)))
    # getRectSubPix takes the centre in pixel-index coordinates (pixel i's centre is at i).
    centre = ((x0 + x1) / (2 * factor) - 0.5, (y0 + y1) / (2 * factor) - 0.5)
    return cv2.getRectSubPix(decoded, patch, centre)


def _finish(region: np.ndarray, size: int, flip: bool, bgr: bool) -> np.ndarray:
    """Resize the cropped region to size x size, mirror if asked, and return RGB."""
    resized = cv2.resize(region, (size, size), interpolation=cv2.INTER_AREA)
    # cv2 rather than numpy slicing: a reversed-stride numpy copy of the channel axis costs
    # ~0.6 ms per 224x224 view, a sixth of the whole load; cvtColor/flip take microseconds.
    out = cv2.cvtColor(resized, cv2.COLOR_BGR2RGB) if bgr else resized
    return cv2.flip(out, 1) if flip else out


def _check_crop(crop: str) -> None:
    if crop not in CROP_MODES:
        raise ValueError(f"crop mode must be one of {', '.join(CROP_MODES)}; got {crop!r}")


def _check_size(size: int) -> None:
    if not isinstance(size, int) or isinstance(size, bool) or size < 1:
        raise ValueError(f"size must be a positive int (pixels), got {size!r}")
