"""Fixtures of the evaluator and policy tests: trained tiny adapters (h = 0 and h = 2).

The adapters come from the real trainer (``gemnav_model.train.train`` on the tiny checkpoint
and the tiny frame store of ``model_fixtures``), so their run folders are exactly what
``gemnav-train`` writes. Built once per session.

The h = 0 adapter is trained until greedy decoding gives real trajectories (the evaluator's
waypoint path and ADE/FDE run on model output, not only on parse failures): 100 steps at
lr 3e-3 (10 warm-up) on the 10 trajectory rows of the 14-row manifest, about 6 s on this CPU.
Measured on the fixture manifest's 14 rows (greedy, continuous): 80 steps gave 2 valid
trajectories, 100 steps 14, 150 steps 13 (the misses: the end token one position early or
late). Trajectory rows only, because with batch 1 and the CE averaged over a row's target
tokens a 3-token stop row weighs its first token 6x more than an 18-token trajectory row does:
on the mixed manifest the tiny model first learns to stop everywhere (14/14 goal_reached after
100 steps). The h = 2 adapter (2 steps) only has to load and run.
"""

# Fixtures imported from a shared module are redefined as test arguments by design.
# ruff: noqa: F811

from __future__ import annotations

from pathlib import Path
from typing import Any

import pyarrow.compute as pc
import pytest
from model_fixtures import data_dir, manifest_table, tiny_dir  # noqa: F401

from gemnav_data.manifest import TARGET_TRAJECTORY, write_manifest

_RUNS: dict[str, Path] = {}

TRAINED_STEPS, TRAINED_LR, TRAINED_WARMUP = 100, 3e-3, 10


def trajectory_manifest(path: Path, history: int = 0) -> Path:
    """The trajectory rows of the shared 14-row fixture manifest (same frames, same seed)."""
    table = manifest_table(14, history, seed=0)
    table = table.filter(pc.equal(table["target"], TARGET_TRAJECTORY))
    return write_manifest(table, {"build": {"seed": 0, "history": history}}, path)


def trained_run(tiny: Path, data: Path, history: int, out: Path) -> Path:
    key = f"h{history}"
    if key not in _RUNS:
        from gemnav_model.config import TrainConfig
        from gemnav_model.train import train

        if history == 0:
            manifest = trajectory_manifest(out / "traj_h0.parquet")
            steps, lr, warmup = TRAINED_STEPS, TRAINED_LR, TRAINED_WARMUP
        else:
            manifest = data / "manifests" / f"m_h{history}.parquet"
            steps, lr, warmup = 2, 1e-3, 0
        cfg = TrainConfig(
            model=str(tiny),
            manifests=(str(manifest),),
            frames=(str(data / "frames"),),
            out=str(out / f"run_{key}"),
            steps=steps,
            warmup_steps=warmup,
            lr=lr,
            save_every=0,
            log_every=10,
            num_workers=0,
            seed=0,
        )
        _RUNS[key] = train(cfg, log=lambda msg: None)
    return _RUNS[key]


@pytest.fixture(scope="session")
def run_h0(tiny_dir: Path, data_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return trained_run(tiny_dir, data_dir, 0, tmp_path_factory.mktemp("runs"))


@pytest.fixture(scope="session")
def run_h2(tiny_dir: Path, data_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return trained_run(tiny_dir, data_dir, 2, tmp_path_factory.mktemp("runs"))


@pytest.fixture(scope="session")
def tiny_policy(tiny_dir: Path) -> Any:
    """The untrained tiny model as an optimised policy (compile off: CPU)."""
    from gemnav_model.policy import Policy

    return Policy.load(tiny_dir, compile=False)
