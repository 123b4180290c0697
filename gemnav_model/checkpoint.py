"""Resumable training state: one folder per saved step under ``RUN_DIR/checkpoints``.

``step_NNNNNNNN/`` holds

- the LoRA adapter at that step in peft's format (``adapter_config.json``,
  ``adapter_model.safetensors``) beside a ``gemnav.json`` whose ``steps`` is that step, so
  ``gemnav-eval --adapter RUN/checkpoints/step_NNNNNNNN`` evaluates it like a finished run (the
  stop tracking over training of the paper's aux ablation);
- ``state.pt``: the optimiser and scheduler state, every RNG state, the data position
  (micro-batches consumed per process) and the fingerprints of the base model and manifests
  (``--resume`` refuses changed inputs), so ``--resume`` continues exactly where an
  uninterrupted run would be. It holds only tensors, numbers, strings, lists and dicts and is
  read with ``torch.load(weights_only=True)``: a crafted state file (a pickle that would run
  code) is refused, never executed. The Python and numpy RNG states are stored as plain
  integers, not as the pickled objects their ``getstate`` returns.

A checkpoint is written to a temporary folder and renamed, so a kill during saving never leaves
a half checkpoint that looks whole; the newest ``keep`` (``--keep-checkpoints``) are kept. A
checkpoint whose adapter holds a non-finite value is never written.
"""

from __future__ import annotations

import json
import os
import pickle
import random
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import torch
from peft import get_peft_model_state_dict

from gemnav_data.framestore import write_json_atomic
from gemnav_model.errors import GemNavModelError
from gemnav_model.run import CHECKPOINTS_DIR, RUN_INFO_FILE, RUN_INFO_VERSION

STATE_FILE = "state.pt"
KEEP_CHECKPOINTS = 2


def rng_state() -> dict[str, Any]:
    """Every RNG state as tensors and plain numbers (loadable with ``weights_only=True``)."""
    version, mt, gauss = random.getstate()
    name, keys, pos, has_gauss, cached = np.random.get_state()  # noqa: NPY002 - global state
    state: dict[str, Any] = {
        "python": {"version": int(version), "state": list(mt), "gauss": gauss},
        "numpy": {
            "name": str(name),
            "keys": torch.from_numpy(np.asarray(keys, np.int64)),
            "pos": int(pos),
            "has_gauss": int(has_gauss),
            "cached_gaussian": float(cached),
        },
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    py = state["python"]
    random.setstate((py["version"], tuple(py["state"]), py["gauss"]))
    n = state["numpy"]
    np.random.set_state(  # noqa: NPY002
        (
            n["name"],
            n["keys"].numpy().astype(np.uint32),
            n["pos"],
            n["has_gauss"],
            n["cached_gaussian"],
        )
    )
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def non_finite_tensors(tensors: dict[str, torch.Tensor]) -> list[str]:
    """Names of the tensors holding a NaN or an infinity."""
    return [k for k, v in tensors.items() if v.is_floating_point() and not torch.isfinite(v).all()]


def save_checkpoint(
    out: Path,
    step: int,
    model: Any,
    opt: Any,
    sched: Any,
    position: int,
    world_size: int = 1,
    inputs: dict[str, Any] | None = None,
    run_info: dict[str, Any] | None = None,
    keep: int = KEEP_CHECKPOINTS,
) -> Path:
    """``checkpoints/step_NNNNNNNN/`` (adapter, gemnav.json, state.pt) via a temporary folder
    and a rename; older ones beyond the newest ``keep`` are removed."""
    adapter = get_peft_model_state_dict(model)
    bad = non_finite_tensors(adapter)
    if bad:
        raise GemNavModelError(
            f"step {step}: the adapter holds non-finite values ({len(bad)} tensors, first "
            f"{bad[0]}); no checkpoint written. Lower --lr or raise --warmup-steps"
        )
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
            "adapter": adapter,
            "optimizer": opt.state_dict(),
            "scheduler": sched.state_dict(),
            "rng": rng_state(),
            "inputs": inputs or {},  # base model + manifest fingerprints (run.run_inputs)
        },
        tmp / STATE_FILE,
    )
    model.save_pretrained(str(tmp))
    (tmp / "README.md").unlink(missing_ok=True)  # peft's blank card; the run folder has ours
    if run_info is not None:
        write_json_atomic(
            {"version": RUN_INFO_VERSION, **run_info, "steps": step, "checkpoint_step": step},
            tmp / RUN_INFO_FILE,
        )
    shutil.rmtree(final, ignore_errors=True)
    os.replace(tmp, final)
    for old in sorted(root.glob("step_*"))[:-keep]:
        shutil.rmtree(old, ignore_errors=True)
    return final


def load_state(path: Path, device: torch.device | str) -> dict[str, Any]:
    """``state.pt`` read with ``weights_only=True``; anything else in it is refused."""
    try:
        state = torch.load(path, map_location=device, weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, ValueError, TypeError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise GemNavModelError(
            f"{path}: refused: not a gemnav-train checkpoint state that loads as plain tensors "
            f"and numbers ({first}); nothing in it was run. Delete {path.parent} to resume "
            "from an earlier checkpoint, or start the run again with --overwrite"
        ) from None
    need = ("step", "adapter", "optimizer", "scheduler", "rng")
    if not isinstance(state, dict) or any(k not in state for k in need):
        raise GemNavModelError(
            f"{path}: not a gemnav-train checkpoint state (needs {', '.join(need)}); delete "
            f"{path.parent} or start the run again with --overwrite"
        )
    return state


def latest_checkpoint(out: Path) -> Path | None:
    done = sorted(p for p in (out / CHECKPOINTS_DIR).glob("step_*") if (p / STATE_FILE).is_file())
    return done[-1] if done else None


def truncate_metrics(path: Path, step: int) -> None:
    # A killed run may have logged steps past its last checkpoint; those are redone.
    if path.is_file():
        keep = [ln for ln in path.read_text().splitlines() if ln and json.loads(ln)["step"] <= step]
        path.write_text("".join(ln + "\n" for ln in keep))
