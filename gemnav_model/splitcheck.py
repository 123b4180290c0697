"""Training never mixes splits: the manifests of a run, and a warm start's parent, must agree.

A manifest records its split (``gemnav`` metadata, ``split``: the val and train source groups
and their fingerprint). ``check_manifests`` refuses, naming both files, a mix in which two
manifests of one corpus put a common source group in different splits, and a warm start whose
parent run (``gemnav.json``, ``splits``) was trained with a common group in another split: a
validation bag would otherwise reach the weights. ``run_record`` is what a run folder records:
the split of each corpus and the history stride in seconds (the policy compares it with the
spacing of the frames it is given).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from gemnav_data.manifest import read_meta
from gemnav_model.errors import GemNavModelError


def manifest_split(path: Path) -> dict[str, Any]:
    """corpus, val and train groups, fingerprint and history stride (s) of a manifest."""
    meta = read_meta(path)
    block = meta.get("split") or {}
    groups = meta.get("counts", {}).get("source_groups", {})
    return {
        "corpus": meta.get("frame_store", {}).get("corpus", ""),
        "val": sorted(block.get("val_groups", groups.get("val", []))),
        "train": sorted(block.get("train_groups", groups.get("train", []))),
        "fingerprint": block.get("fingerprint"),
        "history_stride_s": meta.get("timing", {}).get("history_stride_s"),
    }


def _conflict(a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    """Groups one side puts in val and the other in train."""
    return sorted((set(a["val"]) & set(b["train"])) | (set(a["train"]) & set(b["val"])))


def check_manifests(manifests: list[Path], parent: dict[str, Any] | None = None,
                    parent_dir: Path | None = None) -> None:
    """Refuse disagreeing splits within the mix and against a warm start's parent run."""
    info = [(m, manifest_split(m)) for m in manifests]
    for i, (ma, a) in enumerate(info):
        for mb, b in info[i + 1:]:
            if a["corpus"] != b["corpus"]:
                continue
            bad = _conflict(a, b)
            if bad:
                raise GemNavModelError(
                    f"{ma} and {mb} disagree on the {a['corpus']} split (split fingerprints "
                    f"{a['fingerprint']} vs {b['fingerprint']}; e.g. {bad[:3]} is val in one, "
                    "train in the other); rebuild them with the same --split-seed or the same "
                    "--val-groups list")
    if parent is None:
        return
    recorded = parent.get("splits")
    if recorded is None:
        print(f"gemnav-train: warning: warm-start run {parent_dir} records no split; "
              "cannot check it was trained on the same split", file=sys.stderr)
        return
    for m, a in info:
        p = recorded.get(a["corpus"])
        if p is None:
            continue
        bad = _conflict(a, p)
        if bad:
            raise GemNavModelError(
                f"{m}: its {a['corpus']} split (fingerprint {a['fingerprint']}) differs from "
                f"the one warm-start run {parent_dir} was trained on (fingerprint "
                f"{p.get('fingerprint')}; e.g. {bad[:3]} changed split); rebuild the manifest "
                "with the parent's --split-seed / --val-groups")


def run_record(manifests: list[Path]) -> dict[str, Any]:
    """``splits`` (per corpus: fingerprint, val and train groups) and ``history_stride_s``
    (per corpus: seconds between history frames in its manifests)."""
    splits: dict[str, Any] = {}
    strides: dict[str, float] = {}
    for m in manifests:
        s = manifest_split(m)
        entry = splits.setdefault(s["corpus"], {"fingerprint": s["fingerprint"],
                                                "val": [], "train": []})
        entry["val"] = sorted(set(entry["val"]) | set(s["val"]))
        entry["train"] = sorted(set(entry["train"]) | set(s["train"]))
        if s["history_stride_s"] is not None:
            strides[s["corpus"]] = float(s["history_stride_s"])
    return {"splits": splits, "history_stride_s": strides}
