"""The GPU training modes, exercised on the CPU: gradient checkpointing and bf16.

On a GPU the trainer turns both on by default; here they are forced on, so the code path the
paper's runs take is run and compared with the fp32, no-checkpointing reference.
"""
# Fixtures are imported from model_fixtures and rebound as test arguments:
# ruff: noqa: F401, F811

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from model_fixtures import data_dir, tiny_dir, write_test_manifest
from safetensors.torch import load_file

from gemnav_model import config as configmod
from gemnav_model.train import train

QUIET: Any = lambda msg: None  # noqa: E731


@pytest.fixture(scope="module")
def pose_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("modes")
    write_test_manifest(root / "pose.parquet", n_rows=4, modalities=(4,), seed=5)
    return root


def _run(tiny_dir: Path, data_dir: Path, pose_data: Path, out: Path, **kw: Any) -> Path:
    base = {"model": str(tiny_dir), "manifests": ["pose.parquet"],
            "manifest_dir": str(pose_data), "frames": str(data_dir / "frames"),
            "out": str(out), "steps": 2, "warmup_steps": 1, "lr": 1e-3, "num_workers": 0,
            "log_every": 1, "save_every": 100, "runs_dir": str(out.parent)}
    return train(configmod.resolve(base, kw), log=QUIET)


def _losses(run: Path) -> np.ndarray:
    lines = (run / "metrics.jsonl").read_text().splitlines()
    return np.array([json.loads(line)["loss"] for line in lines])


def _adapter(run: Path) -> dict[str, np.ndarray]:
    return {k: v.float().numpy() for k, v in load_file(run / "adapter_model.safetensors").items()}


def test_gradient_checkpointing_matches_plain_training(tiny_dir: Path, data_dir: Path,
                                                       pose_data: Path, tmp_path: Path) -> None:
    plain = _run(tiny_dir, data_dir, pose_data, tmp_path / "plain", grad_checkpointing="off")
    ckpt = _run(tiny_dir, data_dir, pose_data, tmp_path / "ckpt", grad_checkpointing="on")
    np.testing.assert_allclose(_losses(ckpt), _losses(plain), rtol=1e-5)
    a, b = _adapter(plain), _adapter(ckpt)
    assert a.keys() == b.keys() and a
    for k in a:
        np.testing.assert_allclose(b[k], a[k], atol=1e-6)
    # the LoRA B matrices moved off their zero init: the comparison is not between no-ops
    assert any(np.abs(v).max() > 0 for k, v in a.items() if "lora_B" in k)


def test_bf16_training_runs_close_to_fp32(tiny_dir: Path, data_dir: Path, pose_data: Path,
                                          tmp_path: Path) -> None:
    fp32 = _run(tiny_dir, data_dir, pose_data, tmp_path / "fp32", dtype="float32")
    bf16 = _run(tiny_dir, data_dir, pose_data, tmp_path / "bf16", dtype="bfloat16",
                grad_checkpointing="on")
    lf, lb = _losses(fp32), _losses(bf16)
    assert np.isfinite(lb).all()
    # bf16 keeps ~3 significant digits: the first-step loss agrees to a few percent
    assert abs(lb[0] - lf[0]) / lf[0] < 0.05
    gemnav = json.loads((bf16 / "gemnav.json").read_text())
    assert "bfloat16" in json.dumps(gemnav)
