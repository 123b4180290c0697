"""What a robot passes to ``Policy.step``: checked, then turned into model views.

Each image may be given three ways, and each goes through the same decoder as a path in
training:

- JPEG bytes (``bytes``, ``bytearray``, ``memoryview``) or a JPEG file path (``str``/``Path``):
  decoded by ``images.decode_view``, exactly as training and the evaluator decode frame-store
  files (reduced-size decode for big frames). A robot that records or streams JPEGs, or wants
  bit-identical preprocessing with training, passes these.
- A raw HxWx3 uint8 array (what a live camera driver gives; BGR from cv2 unless the policy
  was built with ``bgr=False``): ``images.prepare_view`` at full resolution. On a frame at least
  twice the model size this differs from the JPEG path by a level or two per pixel (the JPEG
  path decodes at reduced scale), which can change a token of an undertrained adapter.

Every problem is a ``GemNavModelError`` naming the argument (``current_image``, ``history[1]``,
``goal_image``, ``goal_xy``) and saying what is expected.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gemnav_data.manifest import MODALITY_EGO, MODALITY_EGO_POSE, MODALITY_POSE
from gemnav_model.errors import GemNavModelError
from gemnav_model.images import decode_view, jpeg_size, prepare_view, read_image_file
from gemnav_model.tokens import BOUND_M

MIN_SIDE_PX = 16

ImageInput = np.ndarray | bytes | bytearray | memoryview | str | Path


@dataclass(frozen=True)
class Frame:
    """One checked image: either a raw array or JPEG bytes, with its size in pixels."""

    name: str
    width: int
    height: int
    array: np.ndarray | None = None
    jpeg: bytes | None = None
    source: str = ""  # the file a JPEG came from, for messages

    def describe(self) -> str:
        kind = "array" if self.array is not None else "JPEG"
        return f"{self.width}x{self.height} {kind}"


def as_frame(name: str, image: Any) -> Frame:
    """Check one image argument; JPEG paths are read here (errors name the file)."""
    if isinstance(image, np.ndarray):
        check_array(name, image)
        return Frame(name, int(image.shape[1]), int(image.shape[0]), array=image)
    source = f"Policy.step: {name}"
    if isinstance(image, str | Path):
        path = Path(image)
        data = read_image_file(path, context=f"Policy.step: {name}: ")
        source = f"Policy.step: {name} ({path})"
    elif isinstance(image, bytes | bytearray | memoryview):
        data = bytes(image)
    else:
        raise GemNavModelError(
            f"Policy.step: {name} must be a numpy HxWx3 uint8 array, JPEG bytes or a JPEG file "
            f"path, got {type(image).__name__}"
        )
    width, height = jpeg_size(data, source)
    _check_side(name, width, height)
    return Frame(name, width, height, jpeg=data, source=source)


def check_array(name: str, img: np.ndarray) -> None:
    if img.ndim != 3 or img.shape[2] != 3:
        raise GemNavModelError(
            f"Policy.step: {name} has shape {img.shape}; expected HxWx3 (3 colour "
            "channels, BGR from cv2); convert grayscale/BGRA with cv2.cvtColor"
        )
    if img.dtype != np.uint8:
        raise GemNavModelError(f"Policy.step: {name} has dtype {img.dtype}; expected uint8 (0-255)")
    _check_side(name, img.shape[1], img.shape[0])


def _check_side(name: str, width: int, height: int) -> None:
    if min(width, height) < MIN_SIDE_PX:
        raise GemNavModelError(
            f"Policy.step: {name} is {width}x{height} px; frames must be "
            f"at least {MIN_SIDE_PX} px on each side"
        )


def view(frame: Frame, *, crop: str, size: int, bgr: bool) -> np.ndarray:
    """The (size, size, 3) RGB model view: ``decode_view`` for JPEG, ``prepare_view`` for arrays."""
    try:
        if frame.jpeg is not None:
            return decode_view(frame.jpeg, crop=crop, size=size, source=frame.source)  # type: ignore[arg-type]
        assert frame.array is not None
        return prepare_view(frame.array, crop=crop, size=size, bgr=bgr)  # type: ignore[arg-type]
    except ValueError as exc:
        raise GemNavModelError(f"Policy.step: {frame.name}: {exc}") from exc


def frame_key(frame: Frame, crop: str, size: int, bgr: bool) -> str:
    """A frame's identity as the model sees it: its bytes and how they are prepared."""
    if frame.jpeg is not None:
        return digest("jpeg", frame.jpeg, crop, size)
    return digest("array", frame.array, crop, size, bgr)


def digest(*parts: Any) -> str:
    h = hashlib.sha1()
    for p in parts:
        if isinstance(p, np.ndarray):
            h.update(f"{p.shape}{p.dtype}".encode())
            h.update(np.ascontiguousarray(p).data)
        elif isinstance(p, bytes):
            h.update(p)
        else:
            h.update(repr(p).encode())
    return h.hexdigest()


def modality_of(has_goal_image: bool, has_goal_xy: bool) -> int:
    """Image only 6, coordinate only 4, both 5, neither an error."""
    if not (has_goal_image or has_goal_xy):
        raise GemNavModelError(
            "Policy.step: no goal; pass goal_image (ego, modality 6), goal_xy (pose, 4) or both (5)"
        )
    if has_goal_image and has_goal_xy:
        return MODALITY_EGO_POSE
    return MODALITY_EGO if has_goal_image else MODALITY_POSE


def check_history(
    history: Sequence[Frame], current: Frame, window: int, trained_window: int
) -> None:
    if len(history) != window:
        raise GemNavModelError(
            f"Policy.step: got {len(history)} history frames, this policy's window is "
            f"h={window} (trained with h={trained_window}); pass exactly h past frames, oldest "
            "first (repeat the oldest at start-up), or load with history=N for an unmatched window"
        )
    for k, f in enumerate(history):
        if (f.width, f.height) != (current.width, current.height):
            raise GemNavModelError(
                f"Policy.step: history[{k}] is {f.describe()}, the current frame "
                f"{current.describe()}; history frames come from the same camera"
            )


def goal_coordinate(goal_xy: Sequence[float] | np.ndarray) -> tuple[np.ndarray, bool]:
    """The goal as two floats clamped to the value bins' range, and whether it was clamped."""
    xy = np.asarray(goal_xy, dtype=np.float64)
    if xy.shape != (2,) or not np.isfinite(xy).all():
        raise GemNavModelError(
            f"Policy.step: goal_xy must be two finite numbers (x forward, y left, "
            f"metres, body frame), got {np.asarray(goal_xy).tolist()!r}"
        )
    clamped = np.clip(xy, -BOUND_M, BOUND_M)
    return clamped, bool((clamped != xy).any())
