"""The run folder: its checks before a run starts, and ``gemnav.json``, what a trained adapter
needs to be used again.

``prepare_run_dir`` refuses a non-empty --out that is not a gemnav-train run (a user's files)
without --overwrite, a run without --resume or --overwrite, and a --resume whose config, base
model or manifests differ from the ones the run started with (fingerprints in config.json).

``gemnav.json`` records the resolved training config, the token mapping (value bins and role
tokens by string and id), crop mode, image size and soft-token budget, history depth, base model
path and fingerprint, and the manifests' fingerprints. The evaluator, the policy and a
warm-starting phase read it through ``read_run_info`` and refuse a run whose base model or token
mapping does not match the model they load (``check_compatible``).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from gemnav_data.errors import GemNavDataError
from gemnav_data.framestore import read_json_object, write_json_atomic
from gemnav_data.paths import refuse_output_over_inputs
from gemnav_model import config as configmod
from gemnav_model.config import TrainConfig
from gemnav_model.errors import GemNavModelError
from gemnav_model.lora import ADAPTER_CONFIG, ADAPTER_WEIGHTS
from gemnav_model.tokens import TokenMap

RUN_INFO_FILE = "gemnav.json"
# The resolved config, written when a run starts, plus ``inputs``: the base model's and each
# manifest's fingerprint then, which ``--resume`` checks (a changed input is another run).
RUN_CONFIG_FILE = "config.json"
INPUTS_KEY = "inputs"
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


def run_inputs(model: str | Path, base_fingerprint: str, manifests: list[Path]) -> dict[str, Any]:
    """What a run's result depends on beyond its config: the base model and manifest bytes."""
    return {
        "base_model": {"path": str(Path(model).resolve()), "fingerprint": base_fingerprint},
        "manifests": [
            {"path": str(m.resolve()), "fingerprint": file_fingerprint(m)} for m in manifests
        ],
    }


def check_same_inputs(saved: dict[str, Any], now: dict[str, Any], where: str | Path) -> None:
    """Refuse to resume a run whose base model or a manifest changed since it started."""
    advice = (
        "resume needs the inputs the run started with: restore them (a manifest rebuilt from "
        "the same inputs and seed is byte-identical), or start a new run (another --out, or "
        "--overwrite to replace this one)"
    )
    then, cur = saved.get("base_model", {}), now["base_model"]
    if then.get("fingerprint") != cur["fingerprint"]:
        raise GemNavModelError(
            f"{cur['path']}: base model changed since the run in {where} started (fingerprint "
            f"{then.get('fingerprint')} then, {cur['fingerprint']} now); {advice}"
        )
    old = saved.get("manifests", [])
    if len(old) != len(now["manifests"]):
        raise GemNavModelError(
            f"{where}: the run started with {len(old)} manifests, --resume gives "
            f"{len(now['manifests'])}; {advice}"
        )
    for a, b in zip(old, now["manifests"], strict=True):
        if a.get("fingerprint") != b["fingerprint"]:
            raise GemNavModelError(
                f"{b['path']}: manifest changed since the run in {where} started (fingerprint "
                f"{a.get('fingerprint')} then, {b['fingerprint']} now); {advice}"
            )


# Keys every gemnav-train config.json has: a config.json without them (a model folder's, say)
# is a user's file, not a run.
_RUN_CONFIG_KEYS = frozenset({"model", "manifests", "out", "steps", "lora_rank", "crop"})


def read_run_config(out: Path) -> dict[str, Any] | None:
    """``RUN_DIR/config.json`` if it is a gemnav-train one, else None."""
    try:
        saved = json.loads((out / RUN_CONFIG_FILE).read_text())
    except (OSError, ValueError):
        return None
    return saved if isinstance(saved, dict) and saved.keys() >= _RUN_CONFIG_KEYS else None


def prepare_run_dir(
    cfg: TrainConfig, inputs: dict[str, Any], resume: bool, overwrite: bool, main: bool = True
) -> Path:
    """Check --out before anything is written: a new run needs a new, empty or own folder;
    ``--resume`` the same config and inputs. Only the ``main`` process removes or makes files."""
    out = Path(cfg.out)
    if out.exists() and not out.is_dir():
        raise GemNavModelError(f"--out {out} exists and is not a folder")
    saved = read_run_config(out)
    if resume:
        if saved is None:
            raise GemNavModelError(
                f"{out}: nothing to resume (no gemnav-train {RUN_CONFIG_FILE}); start it without "
                "--resume"
            )
        cfg_path = out / RUN_CONFIG_FILE
        saved_inputs = saved.pop(INPUTS_KEY, None)
        changed = configmod.diff(configmod.from_dict(saved, source=str(cfg_path)), cfg)
        if changed:
            raise GemNavModelError(
                f"{out}: --resume with a different config than the run's: " + "; ".join(changed)
            )
        if saved_inputs is not None:  # runs started before fingerprints were saved have none
            check_same_inputs(saved_inputs, inputs, out)
        return out
    is_run = saved is not None or (out / RUN_INFO_FILE).is_file()
    entries = sorted(os.listdir(out)) if out.is_dir() else []
    if entries and not overwrite:
        if is_run:
            made = [n for n in (RUN_CONFIG_FILE, RUN_INFO_FILE, CHECKPOINTS_DIR) if n in entries]
            raise GemNavModelError(
                f"{out}: already holds a run ({', '.join(made)}); pass --resume to continue it "
                "or --overwrite to start over"
            )
        shown = ", ".join(entries[:5]) + (f", ... ({len(entries)} entries)" if entries[5:] else "")
        raise GemNavModelError(
            f"--out {out} is not empty and is not a gemnav-train run folder (it holds {shown}); "
            f"a run writes {RUN_CONFIG_FILE}, {METRICS_FILE}, README.md and the adapter files "
            "there, replacing files of those names: pick a new or empty folder, or pass "
            "--overwrite to write into it anyway"
        )
    if main:
        if is_run:  # --overwrite of an earlier run: its own files go, anything else stays
            shutil.rmtree(out / CHECKPOINTS_DIR, ignore_errors=True)
            # The old adapter too: a replacement killed before its end must not look finished.
            own = (RUN_CONFIG_FILE, RUN_INFO_FILE, METRICS_FILE, ADAPTER_CONFIG, ADAPTER_WEIGHTS)
            for name in own:
                (out / name).unlink(missing_ok=True)
        out.mkdir(parents=True, exist_ok=True)
    return out


def write_run_info(run_dir: str | Path, info: dict[str, Any]) -> None:
    write_json_atomic({"version": RUN_INFO_VERSION, **info}, Path(run_dir) / RUN_INFO_FILE)


def read_run_info(run_dir: str | Path) -> dict[str, Any]:
    path = Path(run_dir) / RUN_INFO_FILE
    if not path.is_file():
        raise GemNavModelError(
            f"{run_dir}: no {RUN_INFO_FILE}; not a finished gemnav-train run folder "
            "(an interrupted run continues with `gemnav-train --resume --out RUN_DIR`)"
        )
    info = read_json_object(path, "the run folder is damaged: retrain it or restore the file")
    if info.get("version") != RUN_INFO_VERSION:
        raise GemNavModelError(
            f"{path}: run-info version {info.get('version')!r}, "
            f"this toolkit reads {RUN_INFO_VERSION}"
        )
    return info


def run_token_map(info: dict[str, Any], run_dir: str | Path) -> TokenMap:
    return TokenMap.from_json(info["token_map"], source=f"{run_dir}/{RUN_INFO_FILE}")


def refuse_out_inside_inputs(
    out: str | Path, inputs: Sequence[tuple[str, str | Path]], flag: str = "--out"
) -> None:
    """Refuse an output folder that is, or lies inside, something the command reads (a manifest,
    frame store, recipe, adapter or run folder, model folder): writing there, with --overwrite
    or not, could replace or delete the input. The data side's rule (symlinks resolved, hard
    links compared by inode), so every command refuses the same way."""
    try:
        refuse_output_over_inputs(out, list(inputs), flag=flag)
    except GemNavDataError as exc:
        raise GemNavModelError(str(exc)) from None


PARENT_KEYS = ("crop", "image_size", "max_soft_tokens", "history")


def parent_mismatches(
    info: dict[str, Any], run_dir: str | Path, token_map: TokenMap, now: dict[str, Any]
) -> list[str]:
    """How a warm-start parent's inputs differ from this phase's: its token map, crop, image
    size, soft-token budget and history depth (``now`` holds the last four)."""
    out = []
    try:
        token_map.check_same(run_token_map(info, run_dir), f"{run_dir}")
    except GemNavModelError as exc:
        out.append(f"token map: {exc}")
    for key in PARENT_KEYS:
        if info.get(key) != now[key]:
            out.append(f"{key}: parent {info.get(key)!r}, this phase {now[key]!r}")
    return out


def check_compatible(
    run_dir: str | Path, base_fingerprint: str, token_map: TokenMap | None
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
    if token_map is not None:
        token_map.check_same(run_token_map(info, run_dir), f"{run_dir}")
    return info
