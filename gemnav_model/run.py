"""The run folder's ``gemnav.json``: what a trained adapter needs to be used again.

It records the resolved training config, the token mapping (value bins and role tokens by string
and id), crop mode, image size and soft-token budget, history depth, base model path and
fingerprint, and the manifests' fingerprints. The evaluator, the policy and a warm-starting
phase read it through ``read_run_info`` and refuse a run whose base model or token mapping does
not match the model they load (``check_compatible``).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from gemnav_data.framestore import write_json_atomic
from gemnav_model.errors import GemNavModelError
from gemnav_model.tokens import TokenMap

RUN_INFO_FILE = "gemnav.json"
RUN_CONFIG_FILE = "config.json"  # the resolved config, written when a run starts
METRICS_FILE = "metrics.jsonl"
CHECKPOINTS_DIR = "checkpoints"
RUN_INFO_VERSION = 1


def file_fingerprint(path: str | Path) -> str:
    """sha256 of a file's bytes (manifests are byte-identical for the same inputs and seed)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()[:16]


def write_run_info(run_dir: str | Path, info: dict[str, Any]) -> None:
    write_json_atomic({"version": RUN_INFO_VERSION, **info}, Path(run_dir) / RUN_INFO_FILE)


def read_run_info(run_dir: str | Path) -> dict[str, Any]:
    path = Path(run_dir) / RUN_INFO_FILE
    if not path.is_file():
        raise GemNavModelError(
            f"{run_dir}: no {RUN_INFO_FILE}; not a finished gemnav-train run folder "
            "(an interrupted run continues with `gemnav-train --resume --out RUN_DIR`)"
        )
    info: dict[str, Any] = json.loads(path.read_text())
    if info.get("version") != RUN_INFO_VERSION:
        raise GemNavModelError(
            f"{path}: run-info version {info.get('version')!r}, "
            f"this toolkit reads {RUN_INFO_VERSION}"
        )
    return info


def run_token_map(info: dict[str, Any], run_dir: str | Path) -> TokenMap:
    return TokenMap.from_json(info["token_map"], source=f"{run_dir}/{RUN_INFO_FILE}")


def check_compatible(
    run_dir: str | Path, base_fingerprint: str, token_map: TokenMap
) -> dict[str, Any]:
    """Refuse a run trained on another base model or with another token mapping."""
    info = read_run_info(run_dir)
    base = info.get("base_model", {})
    if base.get("fingerprint") != base_fingerprint:
        raise GemNavModelError(
            f"{run_dir}: adapter was trained on base model {base.get('path')!r} (fingerprint "
            f"{base.get('fingerprint')}), the model given has fingerprint {base_fingerprint}; "
            "load the same base model folder"
        )
    token_map.check_same(run_token_map(info, run_dir), f"{run_dir}")
    return info
