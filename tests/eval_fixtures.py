"""Fixtures of the evaluator and policy tests: trained tiny adapters (h = 0 and h = 2).

The adapters come from the real trainer (``gemnav_model.train.train``, two steps on the tiny
checkpoint and the shared tiny manifests of ``model_fixtures``), so their run folders are
exactly what ``gemnav-train`` writes. Built once per session.
"""

# Fixtures imported from a shared module are redefined as test arguments by design.
# ruff: noqa: F811

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from model_fixtures import data_dir, tiny_dir  # noqa: F401

_RUNS: dict[str, Path] = {}


def trained_run(tiny: Path, data: Path, history: int, out: Path) -> Path:
    key = f"h{history}"
    if key not in _RUNS:
        from gemnav_model.config import TrainConfig
        from gemnav_model.train import train

        cfg = TrainConfig(
            model=str(tiny),
            manifests=(str(data / "manifests" / f"m_h{history}.parquet"),),
            frames=str(data / "frames"),
            out=str(out / f"run_{key}"),
            steps=2,
            warmup_steps=0,
            lr=1e-3,
            save_every=0,
            log_every=1,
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
