"""Device selection says what to do, and the policy's own calls raise no deprecation warning."""

# Fixtures imported from a shared module are redefined as test arguments by design.
# ruff: noqa: F811

from __future__ import annotations

import logging
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from eval_fixtures import run_h0, tiny_policy  # noqa: F401
from model_fixtures import data_dir, tiny_dir  # noqa: F401

from gemnav_model.errors import GemNavModelError
from gemnav_model.loading import resolve_device
from gemnav_model.policy import Policy


def test_auto_is_cpu_without_a_gpu() -> None:
    expected = "cuda" if torch.cuda.is_available() else "cpu"
    assert resolve_device("auto").type == expected
    assert resolve_device(None).type == expected


@pytest.mark.skipif(torch.version.cuda is not None, reason="needs a CPU-only torch")
def test_cuda_on_a_cpu_torch_says_how_to_get_one(tiny_dir: Path) -> None:
    with pytest.raises(GemNavModelError, match=r"CPU-only build.*make install CUDA=1"):
        Policy.load(tiny_dir, device="cuda")
    with pytest.raises(GemNavModelError, match="use auto, cpu, cuda or cuda:N"):
        resolve_device("gpu")


def test_optimised_step_warns_about_nothing(tiny_policy: Any,
                                            caplog: pytest.LogCaptureFixture) -> None:
    """No `past_key_values is deprecated` (FutureWarning or transformers' log line) from the
    static-cache path, the one that hands a cache to generate()."""
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 256, (72, 128, 3), dtype=np.uint8)
    pol = tiny_policy.variant(optimized=True, history=0, force_full=True)
    pol.reserve_cache(800)
    with warnings.catch_warnings(record=True) as caught, caplog.at_level(logging.WARNING):
        warnings.simplefilter("always")
        pol.step(frame, goal_image=frame, goal_xy=(2.0, 0.5))
    said = [str(w.message) for w in caught] + [r.getMessage() for r in caplog.records]
    assert not [s for s in said if "past_key_values" in s or "deprecated" in s.lower()], said


def test_eval_checks_frames_before_the_model(data_dir: Path, tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    """A wrong --frames is reported before any model is loaded (here there is none to load)."""
    from gemnav_model.evaluate import main

    manifest = data_dir / "manifests" / "m_h0.parquet"
    rc = main(["--model", str(tmp_path / "no-model"), "--manifest", str(manifest),
               "--frames", str(tmp_path / "frames" / "scand"), "--out", str(tmp_path / "ev")])
    err = capsys.readouterr().err
    assert rc == 2 and "neither" in err and "no-model" not in err, err
