"""What a training run reports while it runs: window means, throughput, memory, validation loss.

``metrics.jsonl`` gets one training row every ``log_every`` steps with the means over the window
since the previous row (``loss``, ``loss_ce``, ``loss_aux`` over every micro-batch of the window,
``grad_norm`` over its optimiser steps, ``grad_norm_max``), the learning rate of the window's last
step (``lr``), ``samples_per_s`` and ``tokens_per_s`` (prompt + target tokens through the model,
every process together), ``peak_mem_gib`` (CUDA: the peak allocated since the previous row; CPU:
the process's peak resident set so far; ``peak_mem_kind`` says which), ``skipped_steps`` (steps
dropped for a non-finite loss or gradient so far) and ``samples`` (per process, the
``[manifest index, sample_id]`` pairs trained on in the window). With ``val_every`` a row
``{"step", "val_loss", "val_loss_ce", "val_loss_aux", "val_samples"}`` every ``val_every``
steps: the losses on a fixed seeded sample of the manifests' val split (the same rows at every
evaluation and on ``--resume``). ``--tensorboard`` mirrors every number into event files under
``RUN_DIR/tensorboard`` (the optional ``tensorboard`` package).
"""

from __future__ import annotations

import json
import resource
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch

from gemnav_model.dataset import ManifestDataset, collate_single
from gemnav_model.errors import GemNavModelError
from gemnav_model.loss import batch_loss
from gemnav_model.tokens import TokenMap

TENSORBOARD_DIR = "tensorboard"
WALL_CLOCK_FIELDS = ("samples_per_s", "tokens_per_s", "peak_mem_gib", "peak_mem_kind")


class Window:
    """Sums since the last logged row."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.parts = np.zeros(3, np.float64)  # loss, ce, aux summed over micro-batches
        self.n_micro = 0
        self.grad_norms: list[float] = []
        self.samples = 0
        self.tokens = 0

    def add_step(self, part_means: list[float], n_micro: int, grad_norm: float) -> None:
        self.parts += np.asarray(part_means[:3], np.float64) * n_micro
        self.n_micro += n_micro
        self.grad_norms.append(grad_norm)

    def row(self, step: int, lr: float, seconds: float) -> dict[str, Any]:
        n = max(self.n_micro, 1)
        loss, ce, aux = (float(x) for x in self.parts / n)
        return {
            "step": step,
            "loss": loss,
            "loss_ce": ce,
            "loss_aux": aux,
            "lr": lr,
            "grad_norm": float(np.mean(self.grad_norms)) if self.grad_norms else None,
            "grad_norm_max": float(np.max(self.grad_norms)) if self.grad_norms else None,
            "window_steps": len(self.grad_norms),
            "samples_per_s": self.samples / max(seconds, 1e-9),
            "tokens_per_s": self.tokens / max(seconds, 1e-9),
        }


def peak_memory(device: torch.device) -> tuple[float, str]:
    """Peak memory in GiB and what it measures; the CUDA peak counter is reset."""
    if device.type == "cuda":
        peak = torch.cuda.max_memory_allocated(device) / 2**30
        torch.cuda.reset_peak_memory_stats(device)
        return peak, "cuda_allocated"
    kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
    return kib / 2**20, "cpu_max_rss"


class Sink:
    """metrics.jsonl (appended line by line) and, optionally, TensorBoard event files."""

    def __init__(self, path: Path, tensorboard_dir: Path | None, purge_step: int | None) -> None:
        self.path = path
        self.writer: Any = None
        if tensorboard_dir is not None:
            writer_cls = tensorboard_writer()
            self.writer = writer_cls(log_dir=str(tensorboard_dir), purge_step=purge_step)

    def write(self, row: dict[str, Any]) -> None:
        with self.path.open("a") as f:
            f.write(json.dumps(row) + "\n")
        if self.writer is not None:
            for k, v in row.items():
                if k != "step" and isinstance(v, int | float) and not isinstance(v, bool):
                    self.writer.add_scalar(
                        k if k.startswith("val_") else f"train/{k}", v, row["step"]
                    )
            self.writer.flush()

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


def tensorboard_writer() -> Any:
    """torch's SummaryWriter; a clear error when the optional package is missing."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        raise GemNavModelError(
            "--tensorboard needs the tensorboard package: pip install 'gemnav[tensorboard]' "
            "(or run without --tensorboard; metrics.jsonl has the same numbers)"
        ) from None
    return SummaryWriter


def val_sample(sizes: list[int], n: int, seed: int) -> list[tuple[int, int]]:
    """A fixed seeded sample of ``n`` (dataset, row) pairs over the val datasets, pooled."""
    pool = [(d, r) for d, size in enumerate(sizes) for r in range(size)]
    rng = np.random.default_rng([seed, 0x7A1])
    pick = rng.choice(len(pool), size=min(n, len(pool)), replace=False)
    return [pool[int(i)] for i in np.sort(pick)]


@torch.no_grad()
def val_losses(
    model: Any,
    datasets: list[ManifestDataset],
    picks: list[tuple[int, int]],
    device: torch.device,
    dtype: torch.dtype,
    token_map: TokenMap,
    lambda_aux: float,
    weighting: str,
) -> dict[str, float]:
    """Mean loss, CE and aux over ``picks``; the model is put back in training mode."""
    was_training = model.training
    model.eval()
    sums = np.zeros(3, np.float64)
    for d, r in picks:
        batch = collate_single([datasets[d][r]])
        raise_item_error(batch)
        parts = batch_loss(model, batch, device, dtype, token_map, lambda_aux, weighting)
        sums += [float(parts.loss), float(parts.ce), float(parts.aux)]
    if was_training:
        model.train()
    mean = sums / max(len(picks), 1)
    return {"val_loss": mean[0], "val_loss_ce": mean[1], "val_loss_aux": mean[2]}


def raise_item_error(batch: dict[str, Any]) -> None:
    """A sample that could not be loaded (see ``ManifestDataset.__getitem__``): one line."""
    if "error" in batch:
        raise GemNavModelError(str(batch["error"]))


def log_to_stderr(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)
