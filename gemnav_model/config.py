"""The training config: one frozen dataclass, loadable from a recipe TOML, overridable by flags.

A recipe is a flat TOML table whose keys are ``TrainConfig`` fields (``gemnav-train --help``
lists them with their meaning). Precedence: command-line flag > recipe > default. The whole
config is validated before any model or manifest is opened, and every problem is reported at
once. ``{h}`` in a manifest name or ``init_adapter`` is replaced by the history depth, so one
phase recipe serves the h = 0, 2 and 4 chains.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, get_args, get_origin, get_type_hints

from gemnav_data.cliopts import DEVICE_HELP, DTYPE_HELP
from gemnav_data.recipes import read_toml
from gemnav_model.errors import GemNavModelError
from gemnav_model.images import CROP_MODES
from gemnav_model.loading import SOFT_TOKEN_BUDGETS
from gemnav_model.loss import LOSS_WEIGHTINGS


def opt(default: Any, help: str) -> Any:
    """A config field with its ``--help`` text (one line, in code)."""
    return dataclasses.field(default=default, metadata={"help": help})


@dataclass(frozen=True)
class TrainConfig:
    """One training phase. Each field's ``help`` metadata is its ``--help`` line."""

    model: str = opt("", "local Gemma 4 checkpoint folder, e.g. make-tiny's (required)")
    manifests: tuple[str, ...] = opt((), "manifests; relative ones under --manifest-dir (required)")
    mix_weights: tuple[float, ...] = opt((), "weight per manifest, e.g. 1,3 (default: 1 each)")
    frames: tuple[str, ...] = opt(("frames",), "frame stores: FRAMES/<corpus> or FRAMES")
    manifest_dir: str = opt("manifests", "where relative manifest names are looked up")
    runs_dir: str = opt("runs", "where a bare init_adapter name is looked up")
    out: str = opt("", "RUN_DIR this phase writes (required)")
    name: str = opt("", "phase name recorded in gemnav.json (default: the RUN_DIR name)")
    split: str = opt("train", "manifest split trained on")
    steps: int = opt(40_000, "optimiser steps (fixed budget)")
    grad_accum: int = opt(1, "micro-batches (of 1 sample) per optimiser step")
    lr: float = opt(1e-4, "AdamW peak learning rate")
    warmup_steps: int = opt(500, "linear warm-up from 0 to lr, then the schedule")
    schedule: str = opt("constant", "after warm-up: constant (paper) | linear | cosine decay to 0")
    weight_decay: float = opt(0.0, "AdamW weight decay (the paper gives none)")
    max_grad_norm: float = opt(1.0, "gradient clipping (0 disables)")
    lambda_aux: float = opt(0.1, "weight of the soft-decoded regression loss (0: CE only)")
    loss_weighting: str = opt("token", "token (paper: CE mean over a row's tokens) | row")
    max_bad_steps: int = opt(0, "non-finite loss/gradient steps skipped before the run stops")
    lora_rank: int = opt(32, "LoRA r")
    lora_alpha: int = opt(16, "LoRA alpha")
    lora_dropout: float = opt(0.0, "LoRA dropout")
    init_adapter: str = opt("", "warm start from this run folder's adapter (fresh optimiser)")
    allow_parent_mismatch: bool = opt(False, "warm start from a parent with other inputs")
    history: int = opt(-1, "history depth h; -1 takes it from the manifest")
    crop: str = opt("stretch", "stretch | top | center (the paper's crop-mode ablation)")
    image_size: int = opt(224, "square input size, pixels")
    max_soft_tokens: int = opt(0, "image-token budget 70|140|280|560|1120; 0: the model folder's")
    seed: int = opt(0, "data order and LoRA init")
    save_every: int = opt(1000, "resumable checkpoint every N steps (0: only at the end)")
    keep_checkpoints: int = opt(2, "newest checkpoints kept (each holds an evaluable adapter)")
    log_every: int = opt(10, "metrics.jsonl line every N steps (window means since the last line)")
    val_every: int = opt(0, "validation loss every N steps on a fixed val sample (0: never)")
    val_samples: int = opt(32, "size of that seeded sample of the manifests' val split")
    tensorboard: bool = opt(False, "also write TensorBoard event files to RUN_DIR/tensorboard")
    num_workers: int = opt(2, "DataLoader worker processes")
    device: str = opt("auto", DEVICE_HELP)
    dtype: str = opt("auto", DTYPE_HELP)
    grad_checkpointing: str = opt("auto", "auto (on a GPU) | on | off")

    def as_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}


SCHEDULES = ("constant", "linear", "cosine")

# Values past these are typos or attacks (``--history 1000000`` would allocate gigabytes), not
# experiments; each is well above anything the paper's runs use.
UPPER_BOUNDS: dict[str, float] = {
    "steps": 10_000_000,
    "grad_accum": 4096,
    "lr": 1.0,
    "warmup_steps": 10_000_000,
    "weight_decay": 10.0,
    "max_grad_norm": 1e6,
    "lambda_aux": 1000.0,
    "max_bad_steps": 1000,
    "lora_rank": 1024,
    "lora_alpha": 65536,
    "history": 64,
    "image_size": 4096,
    "seed": 2**32 - 1,
    "save_every": 10_000_000,
    "keep_checkpoints": 10_000,
    "log_every": 10_000_000,
    "val_every": 10_000_000,
    "val_samples": 100_000,
    "num_workers": 256,
}

FIELD_TYPES: dict[str, Any] = dict(get_type_hints(TrainConfig))
VALID_KEYS = tuple(FIELD_TYPES)


def field_help() -> dict[str, str]:
    """Each field's one-line ``--help`` text, ending with its default."""
    out = {}
    for f in dataclasses.fields(TrainConfig):
        text = str(f.metadata.get("help", ""))
        if "default" not in text and not text.endswith("(required)"):
            value = f.default
            shown = ",".join(map(str, value)) if isinstance(value, tuple) else str(value)
            text = f"{text} (default: {shown or 'none'})"
        out[f.name] = text
    return out


def _coerce(key: str, value: Any, problems: list[str], where: str) -> Any:
    typ = FIELD_TYPES[key]
    if get_origin(typ) is tuple:
        inner = get_args(typ)[0]
        items = value.split(",") if isinstance(value, str) else value
        if not isinstance(items, list | tuple):
            problems.append(f"{where}{key}: expected a list, got {value!r}")
            return None
        try:
            out = tuple(
                inner(x.strip()) if isinstance(x, str) else inner(x) for x in items if x != ""
            )
        except (TypeError, ValueError):
            problems.append(f"{where}{key}: expected a list of {inner.__name__}, got {value!r}")
            return None
        if inner is float and not all(math.isfinite(x) for x in out):
            problems.append(f"{where}{key}: every value must be finite, got {value!r}")
            return None
        return out
    if typ is float and isinstance(value, int | float) and not isinstance(value, bool):
        if not math.isfinite(value):
            problems.append(f"{where}{key}: must be a finite number, got {value!r}")
            return None
        return float(value)
    if typ is bool and not isinstance(value, bool):
        problems.append(f"{where}{key}: expected true or false (a TOML boolean), got {value!r}")
        return None
    if not isinstance(value, typ) or (typ is int and isinstance(value, bool)):
        problems.append(f"{where}{key}: expected {typ.__name__}, got {value!r}")
        return None
    return value


def read_recipe(path: str | Path) -> dict[str, Any]:
    return read_toml(path, "training recipe")


def resolve(
    recipe: dict[str, Any] | None, flags: dict[str, Any], source: str = "recipe"
) -> TrainConfig:
    """Defaults < recipe < flags (flags given as None are absent); validated in full."""
    problems: list[str] = []
    values: dict[str, Any] = {}
    for where, layer in ((f"{source}: ", recipe or {}), ("flag --", flags)):
        unknown = sorted(k for k in layer if k not in FIELD_TYPES)
        if unknown:
            problems.append(
                f"{where.rstrip(': -')}: unknown keys {unknown}; "
                f"valid keys: {', '.join(VALID_KEYS)}"
            )
        for k, v in layer.items():
            if k in FIELD_TYPES and v is not None:
                coerced = _coerce(k, v, problems, where)
                if coerced is not None:
                    values[k] = coerced
    if problems:
        raise GemNavModelError("invalid training config:\n  " + "\n  ".join(problems))
    cfg = TrainConfig(**values)
    if cfg.history >= 0:
        h = cfg.history
        cfg = dataclasses.replace(
            cfg,
            manifests=tuple(m.replace("{h}", str(h)) for m in cfg.manifests),
            init_adapter=cfg.init_adapter.replace("{h}", str(h)),
        )
    validate(cfg)
    return cfg


def validate(cfg: TrainConfig) -> None:
    p: list[str] = []
    if not cfg.model:
        p.append("model: required (--model DIR)")
    if not cfg.manifests:
        p.append("manifests: at least one manifest required (--manifest M)")
    if any("{h}" in m for m in (*cfg.manifests, cfg.init_adapter)):
        p.append("manifests/init_adapter use {h}: set history (--history H)")
    if cfg.mix_weights and len(cfg.mix_weights) != len(cfg.manifests):
        p.append(f"mix_weights: {len(cfg.mix_weights)} weights for {len(cfg.manifests)} manifests")
    if any(w <= 0 for w in cfg.mix_weights):
        p.append(f"mix_weights: must be positive, got {list(cfg.mix_weights)}")
    if not cfg.out:
        p.append("out: required (--out RUN_DIR)")
    for key in ("steps", "grad_accum", "image_size", "log_every"):
        if getattr(cfg, key) < 1:
            p.append(f"{key}: must be >= 1, got {getattr(cfg, key)}")
    for key in (
        "warmup_steps",
        "save_every",
        "val_every",
        "val_samples",
        "max_bad_steps",
        "seed",
        "num_workers",
        "lora_dropout",
        "weight_decay",
        "max_grad_norm",
        "lambda_aux",
    ):
        if getattr(cfg, key) < 0:
            p.append(f"{key}: must be >= 0, got {getattr(cfg, key)}")
    if cfg.lr <= 0:
        p.append(f"lr: must be > 0, got {cfg.lr}")
    for key, top in UPPER_BOUNDS.items():
        if getattr(cfg, key) > top:
            p.append(f"{key}: {getattr(cfg, key)} is beyond the plausible maximum {top}")
    if cfg.lora_dropout >= 1:
        p.append(f"lora_dropout: must be < 1, got {cfg.lora_dropout}")
    if cfg.schedule not in SCHEDULES:
        p.append(f"schedule: one of {' | '.join(SCHEDULES)}, got {cfg.schedule!r}")
    if cfg.loss_weighting not in LOSS_WEIGHTINGS:
        p.append(
            f"loss_weighting: one of {' | '.join(LOSS_WEIGHTINGS)}, got {cfg.loss_weighting!r}"
        )
    if cfg.keep_checkpoints < 1:
        p.append(f"keep_checkpoints: must be >= 1, got {cfg.keep_checkpoints}")
    if cfg.val_every and cfg.val_samples < 1:
        p.append(f"val_samples: must be >= 1 with val_every, got {cfg.val_samples}")
    if cfg.lora_rank < 1 or cfg.lora_alpha <= 0:
        p.append(f"lora_rank/lora_alpha: must be positive, got {cfg.lora_rank}/{cfg.lora_alpha}")
    if cfg.history < -1:
        p.append(f"history: must be >= 0 (or -1 for the manifest's), got {cfg.history}")
    if cfg.crop not in CROP_MODES:
        p.append(f"crop: must be one of {CROP_MODES}, got {cfg.crop!r}")
    if cfg.max_soft_tokens and cfg.max_soft_tokens not in SOFT_TOKEN_BUDGETS:
        p.append(
            f"max_soft_tokens: must be 0 or one of {SOFT_TOKEN_BUDGETS}, got {cfg.max_soft_tokens}"
        )
    if cfg.grad_checkpointing not in ("auto", "on", "off"):
        p.append(f"grad_checkpointing: auto | on | off, got {cfg.grad_checkpointing!r}")
    if cfg.dtype not in ("auto", "float32", "fp32", "bfloat16", "bf16"):
        p.append(f"dtype: auto | float32 (fp32) | bfloat16 (bf16), got {cfg.dtype!r}")
    if not (cfg.device in ("auto", "cpu", "cuda") or cfg.device.startswith("cuda:")):
        p.append(f"device: auto | cpu | cuda | cuda:N, got {cfg.device!r}")
    if p:
        raise GemNavModelError("invalid training config:\n  " + "\n  ".join(p))


def resolve_paths(cfg: TrainConfig) -> tuple[list[Path], Path | None]:
    """Manifest paths (relative names under manifest_dir) and the warm-start run folder."""
    manifests = []
    for m in cfg.manifests:
        p = Path(m)
        manifests.append(p if p.is_absolute() or p.exists() else Path(cfg.manifest_dir) / p)
    init = None
    if cfg.init_adapter:
        p = Path(cfg.init_adapter)
        init = p if p.is_absolute() or p.exists() else Path(cfg.runs_dir) / p
    return manifests, init


def diff(a: TrainConfig, b: TrainConfig) -> list[str]:
    da, db = a.as_dict(), b.as_dict()
    return [f"{k}: {da[k]!r} vs {db[k]!r}" for k in da if da[k] != db[k]]


def from_dict(d: dict[str, Any], source: str) -> TrainConfig:
    return resolve(d, {}, source=source)


def weights(cfg: TrainConfig) -> tuple[float, ...]:
    return cfg.mix_weights or tuple(1.0 for _ in cfg.manifests)
