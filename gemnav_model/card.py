"""The run folder's ``README.md``: a filled model card instead of peft's blank template.

Written by ``huggingface_hub.ModelCard`` (YAML metadata the Hub reads: ``library_name: peft``,
``base_model``, tags) from ``gemnav.json`` and the last rows of ``metrics.jsonl``: base model and
fingerprint, the chain of phases that led to this adapter, each manifest with its fingerprint,
weight, split and split fingerprint (the one its metadata records, else a digest of its
sorted (trajectory, split) pairs), the training recipe (every
resolved setting), steps, and the final training and validation losses.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq

from gemnav_data.framestore import write_atomic
from gemnav_data.manifest import read_meta

CARD_FILE = "README.md"
# Keys a manifest's metadata may use for the fingerprint of its split assignment.
_SPLIT_KEYS = ("split_fingerprint", "splits_fingerprint")


def read_metrics(path: Path) -> list[dict[str, Any]]:
    if not path.is_file():
        return []
    return [json.loads(x) for x in path.read_text().splitlines() if x.strip()]


def _split_fingerprint(manifest: str) -> str:
    """The split fingerprint the manifest's metadata records, else a digest of its sorted
    (trajectory, split) pairs: the same whenever the same trajectories sit in the same splits."""
    try:
        meta = read_meta(manifest)
        for key in _SPLIT_KEYS:
            if isinstance(meta.get(key), str):
                return str(meta[key])
        pairs = pq.read_table(manifest, columns=["traj_id", "split"]).to_pandas()
    except Exception:  # the card never fails a finished run; the manifest may have moved
        return "n/a"
    text = "\n".join(
        sorted({f"{t}\t{s}" for t, s in zip(pairs["traj_id"], pairs["split"], strict=True)})
    )
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def card_text(info: dict[str, Any], metrics: list[dict[str, Any]]) -> str:
    from huggingface_hub import ModelCard, ModelCardData

    base = info["base_model"]
    data = ModelCardData(
        library_name="peft",
        base_model=base["path"],
        tags=["gemnav", "robot-navigation", "lora"],
    )
    train_rows = [r for r in metrics if "loss" in r]
    val_rows = [r for r in metrics if "val_loss" in r]
    last = train_rows[-1] if train_rows else {}
    lines = [
        f"# {info['name']}: GemNav navigation adapter",
        "",
        "LoRA adapter for a Gemma 4 base model that outputs eight body-frame waypoints as "
        "value-bin tokens, or a stop token (`<goal_reached>` / `<goal_unreachable>`). Written by "
        "`gemnav-train`; `gemnav-eval --adapter THIS_FOLDER` evaluates it.",
        "",
        "## Base model",
        "",
        f"- path: `{base['path']}`",
        f"- fingerprint: `{base['fingerprint']}`",
        f"- crop {info['crop']}, image size {info['image_size']}, soft-token budget "
        f"{info['max_soft_tokens']}, history depth {info['history']}",
        "",
        "## Phases (oldest first)",
        "",
        "| phase | steps | manifests | warm start from | schedule |",
        "|---|---|---|---|---|",
    ]
    for ph in info.get("phases", []):
        lines.append(
            f"| {ph['name']} | {ph['steps']} | {', '.join(ph['manifests'])} | "
            f"{ph.get('init_adapter') or '-'} | {ph.get('schedule', 'constant')} |"
        )
    init = info.get("init_adapter") or {}
    if init.get("mismatch_allowed"):
        lines += ["", "Warm start despite differences (--allow-parent-mismatch): "]
        lines += [f"- {m}" for m in init["mismatch_allowed"]]
    lines += [
        "",
        "## Data",
        "",
        "| manifest | fingerprint | split fingerprint | split | rows | weight |",
        "|---|---|---|---|---|---|",
    ]
    for m in info["manifests"]:
        lines.append(
            f"| `{m['path']}` | `{m['fingerprint']}` | `{_split_fingerprint(m['path'])}` | "
            f"{m['split']} | {m['rows']} | {m['weight']} |"
        )
    lora = info["lora"]
    lines += [
        "",
        "## Training",
        "",
        f"- steps: {info['steps']}; LoRA r={lora['rank']}, alpha={lora['alpha']}, dropout "
        f"{lora['dropout']}, {lora['trainable_params']:,} trainable parameters",
        f"- schedule {info.get('schedule', 'constant')}, loss weighting "
        f"{info.get('loss_weighting', 'token')}",
        "",
        "Recipe (every resolved setting):",
        "",
        "```json",
        json.dumps(info["config"], indent=1, sort_keys=True),
        "```",
        "",
        "## Final metrics",
        "",
    ]
    if last:
        lines.append(
            f"- step {last['step']}: loss {last['loss']:.4f} (CE {last['loss_ce']:.4f}, aux "
            f"{last['loss_aux']:.4f}), mean over the last logging window"
        )
    if val_rows:
        v = val_rows[-1]
        lines.append(
            f"- step {v['step']}: val loss {v['val_loss']:.4f} (CE {v['val_loss_ce']:.4f}, aux "
            f"{v['val_loss_aux']:.4f}) on {v['val_samples']} val rows"
        )
    if not (last or val_rows):
        lines.append("- none logged")
    body = "\n".join(lines) + "\n"
    return str(ModelCard(f"---\n{data.to_yaml()}\n---\n\n{body}"))


def write_model_card(run_dir: Path, info: dict[str, Any], metrics: list[dict[str, Any]]) -> Path:
    path = run_dir / CARD_FILE
    text = card_text(info, metrics)
    write_atomic(path, lambda tmp: tmp.write_text(text))
    return path
