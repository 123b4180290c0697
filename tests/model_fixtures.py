"""Shared fixtures of the model-side tests: the tiny checkpoint, a tiny frame store and manifests.

Import the fixtures you use into a test module (``from model_fixtures import tiny_dir``); the
expensive ones are cached at module level so the whole session builds each only once.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pandas as pd
import pyarrow as pa
import pytest

from gemnav_data.framestore import (
    INDEX_FILE,
    POSES_FILE,
    frame_name,
    poses_table,
    write_table_atomic,
)
from gemnav_data.manifest import MANIFEST_SCHEMA, write_manifest

_CACHE: dict[str, Any] = {}

N_TRAJ = 3
N_FRAMES = 24
IMG_W, IMG_H = 96, 64


def tiny_model_dir(factory: pytest.TempPathFactory) -> Path:
    if "tiny" not in _CACHE:
        from gemnav_model.tiny import make_tiny

        _CACHE["tiny"] = make_tiny(factory.mktemp("tiny") / "model", seed=0)
    return Path(_CACHE["tiny"])


@pytest.fixture(scope="session")
def tiny_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tiny_model_dir(tmp_path_factory)


@pytest.fixture(scope="session")
def tiny_processor(tiny_dir: Path) -> Any:
    if "processor" not in _CACHE:
        from gemnav_model.loading import load_processor

        _CACHE["processor"] = load_processor(tiny_dir)
    return _CACHE["processor"]


@pytest.fixture(scope="session")
def token_map(tiny_processor: Any) -> Any:
    from gemnav_model.tokens import TokenMap

    return TokenMap.from_tokenizer(tiny_processor.tokenizer)


def write_frame_store(
    root: Path,
    corpus: str = "synth",
    seed: int = 0,
    width: int = IMG_W,
    height: int = IMG_H,
) -> Path:
    """A corpus folder of N_TRAJ trajectories x N_FRAMES JPEGs (a ramp and a corner mark), small
    by default; at 1280x720 the reduced-size decode of ``images.decode_view`` is exercised."""
    rng = np.random.default_rng(seed)
    store = root / corpus
    store.mkdir(parents=True)
    rows = []
    for k in range(N_TRAJ):
        traj = f"traj{k:02d}"
        (store / traj / "frames").mkdir(parents=True)
        for f in range(N_FRAMES):
            img = np.zeros((height, width, 3), np.uint8)
            img[:, :, 0] = np.linspace(0, 255, width, dtype=np.uint8)[None, :]  # left-right ramp
            img[:, :, 1] = (40 * k + 5 * f) % 256
            img[: height // 4, : width // 4, 2] = 255  # an asymmetric mark: flips are visible
            img[:, :, 2] += rng.integers(0, 30, size=(height, width), dtype=np.uint8)
            ok, buf = cv2.imencode(".jpg", img)
            assert ok
            (store / traj / frame_name(f)).write_bytes(buf.tobytes())
        n = N_FRAMES
        xyz = np.stack([np.arange(n) * 0.3, np.zeros(n), np.zeros(n)], axis=1)
        quat = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
        table = poses_table(
            np.arange(n, dtype=np.int64) * 50_000_000,
            xyz,
            quat,
            np.zeros((n, 3)),
            np.full(n, width),
            np.full(n, height),
        )
        write_table_atomic(table, store / traj / POSES_FILE)
        rows.append(
            {
                "traj_id": traj,
                "source": f"{traj}.bag",
                "source_group": f"{traj}.bag",
                "robot": "spot",
                "n_frames": n,
                "duration_s": n / 20,
                "path_length_m": 0.3 * n,
                "rate_hz": 20.0,
            }
        )
    pd.DataFrame(rows).to_parquet(store / INDEX_FILE)
    return store


def manifest_table(
    n_rows: int,
    history: int,
    corpus: str = "synth",
    seed: int = 0,
    modalities: tuple[int, ...] = (4, 5, 6),
) -> pa.Table:
    """Manifest rows over the fixture store: cycling modalities, flips and some stop rows."""
    rng = np.random.default_rng(seed)
    rows = []
    for i in range(n_rows):
        traj = f"traj{i % N_TRAJ:02d}"
        t = int(rng.integers(history, N_FRAMES - 9))
        kind = i % 7
        target = "goal_reached" if kind == 5 else "goal_unreachable" if kind == 6 else "trajectory"
        modality = modalities[i % len(modalities)]
        if target == "goal_unreachable" and modality == 4:
            modality = 6  # negatives swap the goal image: image-bearing only
        ks = np.arange(1, 9)
        wp = np.stack([0.4 * ks + rng.normal(0, 0.1, 8), rng.normal(0, 0.5, 8)], axis=1).reshape(-1)
        goal_traj = f"traj{(i + 1) % N_TRAJ:02d}" if target == "goal_unreachable" else traj
        rows.append(
            {
                "sample_id": i,
                "corpus": corpus,
                "traj_id": traj,
                "split": "train",
                "t": t,
                "history": [max(0, t - k) for k in range(history, 0, -1)],
                "goal_traj_id": goal_traj,
                "goal_t": min(N_FRAMES - 1, t + 8),
                "modality": modality,
                "target": target,
                "waypoints": None
                if target == "goal_reached" and i % 2
                else wp.astype(np.float32).tolist(),
                "goal_xy": [float(wp[-2]), float(wp[-1])],
                "goal_dist_m": float(np.hypot(wp[-2], wp[-1])),
                "goal_dyaw_rad": 0.0,
                "flip": bool(i % 2),
                "sampler": "distance",
                "eval_subset": i % 3 == 0,
            }
        )
    return pa.Table.from_pylist(rows, schema=MANIFEST_SCHEMA)


def write_test_manifest(
    path: Path,
    n_rows: int = 14,
    history: int = 0,
    corpus: str = "synth",
    seed: int = 0,
    modalities: tuple[int, ...] = (4, 5, 6),
    overwrite: bool = False,
) -> Path:
    table = manifest_table(n_rows, history, corpus=corpus, seed=seed, modalities=modalities)
    meta = {"build": {"seed": seed, "history": history}}
    return write_manifest(table, meta, path, overwrite=overwrite)


@pytest.fixture(scope="session")
def data_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``frames/synth`` + ``manifests/m_h0.parquet`` and ``m_h2.parquet`` (built once)."""
    if "data" not in _CACHE:
        root = tmp_path_factory.mktemp("data")
        write_frame_store(root / "frames")
        (root / "manifests").mkdir()
        write_test_manifest(root / "manifests" / "m_h0.parquet", history=0)
        write_test_manifest(root / "manifests" / "m_h2.parquet", history=2, seed=1)
        _CACHE["data"] = root
    return Path(_CACHE["data"])
