"""Resumable training state: one folder per saved step under ``RUN_DIR/checkpoints``.

``step_NNNNNNNN/state.pt`` holds the LoRA weights, the optimiser and scheduler state, every RNG
state, the data position (micro-batches consumed per process) and the fingerprints of the base
model and manifests (``--resume`` refuses changed inputs), so ``--resume`` continues
exactly where an uninterrupted run would be. A checkpoint is written to a temporary folder and
renamed, so a kill during saving never leaves a half checkpoint that looks whole; the newest
``KEEP_CHECKPOINTS`` are kept.
"""

from __future__ import annotations

import json
import os
import random
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import torch
from peft import get_peft_model_state_dict

from gemnav_model.run import CHECKPOINTS_DIR

STATE_FILE = "state.pt"
KEEP_CHECKPOINTS = 2


def rng_state() -> dict[str, Any]:
    state: dict[str, Any] = {
        "python": random.getstate(),
        "numpy": np.random.get_state(),  # noqa: NPY002 - global state libraries may use
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])  # noqa: NPY002
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_checkpoint(
    out: Path,
    step: int,
    model: Any,
    opt: Any,
    sched: Any,
    position: int,
    world_size: int = 1,
    inputs: dict[str, Any] | None = None,
) -> Path:
    """``checkpoints/step_NNNNNNNN/state.pt`` via a temporary folder and a rename."""
    root = out / CHECKPOINTS_DIR
    root.mkdir(exist_ok=True)
    final = root / f"step_{step:08d}"
    tmp = root / f".tmp-step_{step:08d}.{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    torch.save(
        {
            "step": step,
            "position": position,
            "world_size": world_size,
            "adapter": get_peft_model_state_dict(model),
            "optimizer": opt.state_dict(),
            "scheduler": sched.state_dict(),
            "rng": rng_state(),
            "inputs": inputs or {},  # base model + manifest fingerprints (run.run_inputs)
        },
        tmp / STATE_FILE,
    )
    shutil.rmtree(final, ignore_errors=True)
    os.replace(tmp, final)
    for old in sorted(root.glob("step_*"))[:-KEEP_CHECKPOINTS]:
        shutil.rmtree(old, ignore_errors=True)
    return final


def latest_checkpoint(out: Path) -> Path | None:
    done = sorted(p for p in (out / CHECKPOINTS_DIR).glob("step_*") if (p / STATE_FILE).is_file())
    return done[-1] if done else None


def truncate_metrics(path: Path, step: int) -> None:
    # A killed run may have logged steps past its last checkpoint; those are redone.
    if path.is_file():
        keep = [ln for ln in path.read_text().splitlines() if ln and json.loads(ln)["step"] <= step]
        path.write_text("".join(ln + "\n" for ln in keep))
