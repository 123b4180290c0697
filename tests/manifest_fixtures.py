"""Frame stores made from poses alone (no images), for the build/validate tests and the bench."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from gemnav_data.framestore import (
    FRAMES_DIR,
    INDEX_FILE,
    POSES_FILE,
    frame_name,
    poses_table,
    write_table_atomic,
)
from gemnav_data.geometry import rpy_to_quat

# One 64x48 JPEG shared by every frame: validate checks that the files exist.
TINY_JPEG = cv2.imencode(".jpg", np.full((48, 64, 3), 128, np.uint8))[1].tobytes()

Traj = tuple[str, str, np.ndarray, np.ndarray, np.ndarray]  # traj_id, group, x, y, yaw


def walk(
    rng: np.random.Generator, n: int, rate_hz: float = 20.0, speed_mps: float = 1.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A walking path: smooth heading changes, speed varying around ``speed_mps``, stops
    (a few seconds of standing still with odometry jitter), the odd turn in place."""
    dt = 1.0 / rate_hz
    seg = rng.integers(int(2 * rate_hz), int(12 * rate_hz), size=n // int(2 * rate_hz) + 2)
    kinds = rng.choice(3, size=seg.size, p=[0.8, 0.15, 0.05])  # walk, stop, turn in place
    kind = np.repeat(kinds, seg)[:n]
    speed = np.where(kind == 0, speed_mps * (0.7 + 0.6 * rng.random()), 0.0)
    speed = speed * (1 + 0.1 * np.sin(np.arange(n) * dt * 0.7))
    # Walking: a weaving heading (turn rate oscillating within +-0.25 rad/s) and, at a few
    # segment starts, a corner (a 1 s turn of up to 90 deg); standing: turns in place.
    weave = 0.25 * np.sin(np.cumsum(rng.normal(0, 0.15, n)))
    corner = np.repeat(rng.uniform(-1.5, 1.5, seg.size) * (rng.random(seg.size) < 0.3), seg)[:n]
    starts = np.zeros(n, bool)
    starts[np.cumsum(seg)[np.cumsum(seg) < n]] = True
    in_corner = np.convolve(starts, np.ones(int(rate_hz)), mode="full")[:n] > 0
    turn = (
        np.where(kind == 2, 0.8, 0.0)
        + np.where(kind == 0, weave, 0.0)
        + np.where(in_corner & (kind == 0), corner, 0.0)
    )
    yaw = np.cumsum(turn * dt) + rng.uniform(-np.pi, np.pi)
    x = np.cumsum(speed * np.cos(yaw) * dt) + rng.normal(0, 0.002, n)
    y = np.cumsum(speed * np.sin(yaw) * dt) + rng.normal(0, 0.002, n)
    yaw = np.mod(yaw + np.pi, 2 * np.pi) - np.pi
    return x, y, yaw


def write_store(root: Path, trajs: list[Traj], rate_hz: float = 20.0,
                images: bool = True) -> Path:
    """Write ``root`` (a corpus folder): poses table and tiny JPEGs per trajectory, the index.

    ``images=False`` writes poses alone (benchmark scale; validate then needs --poses-only).
    """
    root.mkdir(parents=True, exist_ok=True)
    rows = []
    for traj_id, group, x, y, yaw in trajs:
        n = len(x)
        stamp = (np.arange(n) * (1e9 / rate_hz)).astype(np.int64) + 1_000_000_000
        rpy = np.stack([np.zeros(n), np.zeros(n), yaw], axis=1)
        xyz = np.stack([x, y, np.zeros(n)], axis=1)
        table = poses_table(
            stamp, xyz, rpy_to_quat(0.0, 0.0, yaw), rpy, np.full(n, 64), np.full(n, 48)
        )
        (root / traj_id).mkdir(exist_ok=True)
        write_table_atomic(table, root / traj_id / POSES_FILE)
        if images:
            (root / traj_id / FRAMES_DIR).mkdir(exist_ok=True)
            for frame in range(n):
                (root / traj_id / frame_name(frame)).write_bytes(TINY_JPEG)
        rows.append(
            {
                "traj_id": traj_id,
                "source": f"{group}.bag",
                "source_group": group,
                "robot": "spot",
                "n_frames": n,
                "duration_s": n / rate_hz,
                "path_length_m": float(np.hypot(np.diff(x), np.diff(y)).sum()),
                "rate_hz": rate_hz,
            }
        )
    pd.DataFrame(rows).to_parquet(root / INDEX_FILE)
    return root


def walking_store(
    root: Path,
    n_groups: int = 6,
    segs_per_group: int = 2,
    n_frames: int = 300,
    seed: int = 0,
    rate_hz: float = 20.0,
) -> Path:
    """A small corpus of walking trajectories, ``segs_per_group`` segments per bag."""
    rng = np.random.default_rng(seed)
    trajs: list[Traj] = []
    for g in range(n_groups):
        for s in range(segs_per_group):
            x, y, yaw = walk(rng, n_frames, rate_hz)
            trajs.append((f"bag{g:02d}_seg{s}", f"bag{g:02d}", x, y, yaw))
    return write_store(root, trajs, rate_hz)
