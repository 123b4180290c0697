"""Shared test fixtures: tiny JPEGs, known motions, and synthetic recordings written by bagwrite."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from gemnav_data.geometry import rpy_to_quat
from gemnav_data.synthetic.bagwrite import (
    FolderSample,
    ImageSample,
    PoseSample,
    write_image_folder,
    write_recording,
)

DATA = Path(__file__).parent / "data"
T0_NS = 1_700_000_000_000_000_000
_JPEGS: dict[int, bytes] = {}


def tiny_jpeg(i: int = 0) -> bytes:
    """A 32x24 JPEG, one of 8 distinct ones."""
    i %= 8
    if i not in _JPEGS:
        img = np.full((24, 32, 3), 30 * i, dtype=np.uint8)
        img[:, : 4 * (i + 1)] = 255
        _JPEGS[i] = cv2.imencode(".jpg", img)[1].tobytes()
    return _JPEGS[i]


def circle(
    t_s: np.ndarray, radius_m: float = 3.0, speed_mps: float = 1.0
) -> tuple[np.ndarray, np.ndarray]:
    """Counter-clockwise circle about the origin: (n, 3) positions and yaw (rad) at times t_s."""
    a = np.asarray(t_s) * speed_mps / radius_m
    xyz = np.stack([radius_m * np.cos(a), radius_m * np.sin(a), np.zeros_like(a)], axis=-1)
    return xyz, a + np.pi / 2


def line_with_stop(
    t_s: np.ndarray, stop_s: tuple[float, float] = (1.5, 3.0)
) -> tuple[np.ndarray, np.ndarray]:
    """Straight line along x at 1 m/s that stands still between stop_s[0] and stop_s[1]."""
    t = np.asarray(t_s)
    x = np.minimum(t, stop_s[0]) + np.maximum(t - stop_s[1], 0.0)
    return np.stack([x, np.zeros_like(x), np.zeros_like(x)], axis=-1), np.zeros_like(x)


Motion = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


def synth_samples(
    motion: Motion = circle,
    duration_s: float = 3.0,
    odom_hz: float = 50.0,
    cam_hz: float = 15.0,
    seed: int = 0,
    latency_ms: tuple[float, float] = (10.0, 40.0),
    pose_edit: Callable[[np.ndarray, np.ndarray, np.ndarray], None] | None = None,
    zero_image_stamps: bool = False,
    raw: bool = False,
) -> tuple[list[PoseSample], list[ImageSample]]:
    """Pose and image samples of a known motion; receive time = stamp + random latency.

    ``pose_edit(t_s, xyz, yaw)`` may alter the pose arrays in place (jumps, NaNs).
    """
    rng = np.random.default_rng(seed)
    tp = np.arange(0.0, duration_s, 1.0 / odom_hz)
    xyz, yaw = motion(tp)
    if pose_edit is not None:
        pose_edit(tp, xyz, yaw)
    quat = rpy_to_quat(0.0, 0.0, yaw)
    p_stamp = T0_NS + np.round(tp * 1e9).astype(np.int64)
    p_recv = p_stamp + np.round(rng.uniform(*latency_ms, len(tp)) * 1e6).astype(np.int64)
    poses = sorted(
        (
            PoseSample(int(r), int(s), tuple(p), tuple(q))
            for r, s, p, q in zip(p_recv, p_stamp, xyz.tolist(), quat.tolist(), strict=True)
        ),
        key=lambda s: s.recv_ns,
    )
    ti = np.arange(0.05, duration_s - 0.05, 1.0 / cam_hz) + rng.uniform(-0.002, 0.002, 1)
    i_stamp = T0_NS + np.round(ti * 1e9).astype(np.int64)
    i_recv = i_stamp + np.round(rng.uniform(*latency_ms, len(ti)) * 1e6).astype(np.int64)
    images = sorted(
        (
            ImageSample(
                int(r),
                0 if zero_image_stamps else int(s),
                cv2.imdecode(np.frombuffer(tiny_jpeg(k), np.uint8), cv2.IMREAD_COLOR)
                if raw
                else tiny_jpeg(k),
            )
            for k, (r, s) in enumerate(zip(i_recv, i_stamp, strict=True))
        ),
        key=lambda s: s.recv_ns,
    )
    return poses, images


@pytest.fixture
def make_bag(tmp_path: Path) -> Callable[..., Path]:
    """Write a synthetic recording under tmp_path: make_bag(name, fmt, **synth_samples kwargs)."""

    def make(
        name: str,
        fmt: str = "ros1",
        *,
        image_topic: str = "/image_raw/compressed",
        pose_topic: str = "/odom",
        pose_type: str = "odometry",
        compression: str | None = None,
        images: list[ImageSample] | None = None,
        poses: list[PoseSample] | None = None,
        extra_topics: dict[str, Any] | None = None,
        frame_id: str = "odom",
        **kw: Any,
    ) -> Path:
        p_s, i_s = synth_samples(**kw)
        poses, images = (p_s if poses is None else poses), (i_s if images is None else images)
        if fmt.startswith("folder"):
            # every pose is a row; every third row also has an image (taken at its stamp)
            rows = [
                FolderSample(s.stamp_ns, s.xyz_m, s.quat_xyzw, tiny_jpeg(k) if k % 3 == 0 else None)
                for k, s in enumerate(poses)
            ]
            table = "parquet" if fmt.endswith("parquet") else "csv"
            return write_image_folder(tmp_path / name, rows, table=table)  # type: ignore[arg-type]
        suffix = {"ros1": ".bag", "mcap-ros1": ".mcap", "mcap-ros2": ".mcap"}.get(fmt, "")
        return write_recording(
            tmp_path / f"{name}{suffix}",
            fmt,  # type: ignore[arg-type]
            image_topic=image_topic,
            pose_topic=pose_topic,
            poses=poses,
            images=images,
            pose_type=pose_type,
            raw_images=kw.get("raw", False),
            compression=compression,  # type: ignore[arg-type]
            extra_topics=extra_topics,
            frame_id=frame_id,
        )

    return make
