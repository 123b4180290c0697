"""Torch dataset over a manifest and its frame store: one tokenized example per row.

Each item holds the prompt (history views oldest first, current view, the goal view from
``goal_traj_id``/``goal_t`` for image modalities, the goal coordinate for pose modalities) and
the target (18 or 3 ids), tokenized by ``prompt.encode``, plus ``is_trajectory`` and the 16
true waypoint values for the auxiliary loss. A ``flip`` row mirrors every image; its waypoints
and goal are already mirrored in the manifest. Images are decoded by ``images.load_view``
(reduced-size JPEG decoding where the source allows) and loaded in DataLoader workers.

Every frame a manifest needs is checked against the frame store when the dataset is built, so a
missing frame is a clear error before any training step, not a crash hours in.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import torch
from torch.utils.data import Dataset

from gemnav_data.errors import GemNavDataError
from gemnav_data.framestore import INDEX_FILE, FrameStore, find_store, frame_name, open_store
from gemnav_data.manifest import (
    IMAGE_MODALITIES,
    MODALITIES,
    TARGET_TRAJECTORY,
    TARGETS,
    read_manifest,
    read_meta,
)
from gemnav_data.sampling import history_indices
from gemnav_model.errors import GemNavModelError
from gemnav_model.images import CROP_MODES, load_view
from gemnav_model.prompt import PromptInputs, encode, has_goal_image
from gemnav_model.tokens import N_VALUES, TokenMap

IMAGE_SIZE = 224


def resolve_store(frames: str | Path | Sequence[str | Path], corpus: str) -> FrameStore:
    """The store of ``corpus``: each of ``frames`` is a corpus folder (holds index.parquet) or a
    folder above ``<corpus>/``; the first folder above that holds ``<corpus>/`` wins."""
    roots = [Path(frames)] if isinstance(frames, str | Path) else [Path(f) for f in frames]
    for root in roots:
        if (root / corpus / INDEX_FILE).is_file():
            return open_store(root / corpus)
    direct = [r for r in roots if (r / INDEX_FILE).is_file()]
    if len(direct) == 1 or (direct and len(roots) == 1):
        return open_store(direct[0])
    if len(roots) == 1:
        return open_store(find_store(roots[0], corpus))  # its error says what is missing
    raise GemNavModelError(
        f"no frame store for corpus {corpus!r} under {[str(r) for r in roots]}; "
        f"pass --frames with the folder holding {corpus}/index.parquet"
    )


# The columns this dataset reads, and the Arrow type family each must have.
NEEDED_COLUMNS: dict[str, str] = {
    "sample_id": "integer",
    "corpus": "string",
    "traj_id": "string",
    "split": "string",
    "t": "integer",
    "history": "list",
    "goal_traj_id": "string",
    "goal_t": "integer",
    "modality": "integer",
    "target": "string",
    "waypoints": "list",
    "goal_xy": "list",
    "flip": "bool",
    "eval_subset": "bool",
}
def _is_string(t: pa.DataType) -> bool:
    """A string column in any representation: plain, large, or dictionary-encoded (schema v2)."""
    if pa.types.is_dictionary(t):
        t = t.value_type
    return bool(pa.types.is_string(t) or pa.types.is_large_string(t))


_TYPE_CHECKS = {
    "integer": pa.types.is_integer,
    "string": _is_string,
    "list": lambda t: (
        pa.types.is_list(t) or pa.types.is_large_list(t) or pa.types.is_fixed_size_list(t)
    ),
    "bool": pa.types.is_boolean,
}


def check_manifest(path: Path) -> dict[str, Any]:
    """The manifest's metadata after a schema check, reading no rows: a missing column, a column
    of the wrong type or an unreadable metadata blob is one error naming the file and the
    column (run before any model is loaded)."""
    try:
        schema = pq.read_schema(path)
    except FileNotFoundError:
        raise GemNavModelError(f"{path}: manifest not found") from None
    except Exception as exc:
        raise GemNavModelError(f"{path}: not a readable Parquet file ({exc})") from None
    problems = []
    for name, family in NEEDED_COLUMNS.items():
        if name not in schema.names:
            problems.append(f"column {name!r} is missing")
        elif not _TYPE_CHECKS[family](schema.field(name).type):
            problems.append(
                f"column {name!r} has type {schema.field(name).type}, expected {family}"
            )
    if problems:
        raise GemNavModelError(
            f"{path}: not a usable GemNav manifest: {'; '.join(problems)}; rebuild it with "
            "`gemnav-data build`"
        )
    try:
        meta = read_meta(path)
    except GemNavModelError:
        raise
    except GemNavDataError as exc:
        raise GemNavModelError(str(exc)) from None
    except (ValueError, TypeError, UnicodeDecodeError) as exc:  # a damaged metadata blob
        raise GemNavModelError(
            f"{path}: its 'gemnav' metadata is not valid JSON ({exc}); rebuild it with "
            "`gemnav-data build`"
        ) from None
    except AttributeError:
        meta = None
    if not isinstance(meta, dict):
        raise GemNavModelError(
            f"{path}: its 'gemnav' metadata is not a JSON object; rebuild it with "
            "`gemnav-data build`"
        )
    return meta


def read_checked(path: Path) -> tuple[pd.DataFrame, dict[str, Any]]:
    """``read_manifest`` after ``check_manifest``."""
    check_manifest(path)
    return read_manifest(path)


class ManifestDataset(Dataset):
    """Rows of one manifest (optionally one split) as tokenized examples."""

    def __init__(
        self,
        manifest: str | Path,
        frames: str | Path | Sequence[str | Path],
        processor: Any,
        token_map: TokenMap,
        *,
        crop: str = "stretch",
        image_size: int = IMAGE_SIZE,
        split: str | None = "train",
        history: int | None = None,
    ) -> None:
        if crop not in CROP_MODES:
            raise GemNavModelError(f"crop mode must be one of {CROP_MODES}, got {crop!r}")
        self.manifest = Path(manifest)
        df, self.meta = read_checked(self.manifest)
        if split is not None:
            df = df[df["split"] == split].reset_index(drop=True)
        if len(df) == 0:
            raise GemNavModelError(f"{self.manifest}: no rows with split {split!r}")
        self.processor, self.token_map = processor, token_map
        self.crop, self.image_size = crop, image_size
        corpora = sorted(df["corpus"].unique())
        self.stores = {c: resolve_store(frames, c) for c in corpora}
        self._load_columns(df)
        self.robot = self._robots()
        self._validate(history)
        self.check_frames()

    def _load_columns(self, df: Any) -> None:
        self.sample_id = df["sample_id"].to_numpy(np.int64)
        self.corpus = df["corpus"].to_numpy(object)
        self.traj = df["traj_id"].to_numpy(object)
        self.t = df["t"].to_numpy(np.int64)
        self.hist = [np.asarray(h, dtype=np.int64) for h in df["history"]]
        self.goal_traj = df["goal_traj_id"].to_numpy(object)
        self.goal_t = df["goal_t"].to_numpy(np.int64)
        self.modality = df["modality"].to_numpy(np.int64)
        self.target = df["target"].to_numpy(object)
        self.flip = df["flip"].to_numpy(bool)
        self.goal_xy = np.stack([np.asarray(g, np.float64) for g in df["goal_xy"]])
        wp = np.zeros((len(df), N_VALUES), np.float64)
        self.has_wp = np.array([w is not None for w in df["waypoints"]])
        if self.has_wp.any():
            wp[self.has_wp] = np.stack(
                [np.asarray(w, np.float64) for w in df["waypoints"][self.has_wp]]
            )
        self.waypoints = wp

    def _robots(self) -> np.ndarray:
        """Each row's robot from its frame store's index ("" where the index has none)."""
        lookup: dict[tuple[str, str], str] = {}
        for c, store in self.stores.items():
            index = store.index
            if "robot" in index.columns:
                for traj, robot in zip(index["traj_id"], index["robot"], strict=True):
                    lookup[(c, str(traj))] = str(robot)
        return np.array(
            [lookup.get((str(c), str(t)), "") for c, t in zip(self.corpus, self.traj, strict=True)],
            dtype=object,
        )

    def _validate(self, history: int | None) -> None:
        src = str(self.manifest)
        problems = []
        bad_mod = sorted(set(self.modality.tolist()) - set(MODALITIES))
        if bad_mod:
            problems.append(f"modalities {bad_mod} (valid: {MODALITIES})")
        bad_tgt = sorted(set(self.target.tolist()) - set(TARGETS))
        if bad_tgt:
            problems.append(f"targets {bad_tgt} (valid: {TARGETS})")
        no_wp = int(((self.target == TARGET_TRAJECTORY) & ~self.has_wp).sum())
        if no_wp:
            problems.append(f"{no_wp} trajectory rows without waypoints")
        depths = sorted({len(h) for h in self.hist})
        if len(depths) != 1:
            problems.append(f"mixed history depths {depths}")
        elif history is not None and depths[0] != history:
            problems.append(f"history depth {depths[0]}, the run is configured for h={history}")
        if problems:
            raise GemNavModelError(f"{src}: " + "; ".join(problems))
        self.history = depths[0]

    def use_history_window(self, h: int) -> None:
        """Re-derive every row's history for an ``h``-frame window (``t - k*delta``, clamped at
        0), e.g. to run an h = 2 adapter with single-frame input; the new frames are checked."""
        stride = int(self.meta.get("config", {}).get("history_stride", 1) or 1)
        self.hist = [np.asarray(r, np.int64) for r in history_indices(self.t, h, stride)]
        self.history = h
        self.check_frames()

    def check_frames(self) -> None:
        """Every (trajectory, frame) the rows use must exist; one listing per folder."""
        # One (corpus, trajectory, frame) row per image the manifest uses, deduplicated.
        n_hist = np.array([len(h) for h in self.hist])
        goal = np.isin(self.modality, IMAGE_MODALITIES)
        need = pd.DataFrame(
            {
                "corpus": np.concatenate(
                    [self.corpus, np.repeat(self.corpus, n_hist), self.corpus[goal]]
                ),
                "traj": np.concatenate(
                    [self.traj, np.repeat(self.traj, n_hist), self.goal_traj[goal]]
                ),
                "frame": np.concatenate([self.t, *self.hist, self.goal_t[goal]]).astype(np.int64),
            }
        ).drop_duplicates()
        missing: list[str] = []
        for (corpus, traj), group in need.groupby(["corpus", "traj"], sort=True):
            folder = self.stores[str(corpus)].traj_dir(str(traj)) / "frames"
            present = set(os.listdir(folder)) if folder.is_dir() else set()
            names = [Path(frame_name(int(f))).name for f in np.sort(group["frame"].to_numpy())]
            missing += [f"{traj}/frames/{n}" for n in names if n not in present]
        if missing:
            raise GemNavModelError(
                f"{self.manifest}: {len(missing)} frames it needs are missing from the frame store "
                f"{sorted({str(s.root) for s in self.stores.values()})} (first: {missing[0]}); "
                "pass the --frames the manifest was built from, or rebuild the manifest"
            )

    def __len__(self) -> int:
        return len(self.t)

    def view(self, corpus: str, traj: str, frame: int, flip: bool) -> np.ndarray:
        path = self.stores[corpus].image_path(traj, frame)
        return load_view(path, crop=self.crop, flip=flip, size=self.image_size)  # type: ignore[arg-type]

    def prompt_inputs(self, i: int) -> PromptInputs:
        c, traj, flip, m = self.corpus[i], self.traj[i], bool(self.flip[i]), int(self.modality[i])
        goal = (
            self.view(c, self.goal_traj[i], int(self.goal_t[i]), flip)
            if has_goal_image(m)
            else None
        )
        return PromptInputs(
            history_views=[self.view(c, traj, int(f), flip) for f in self.hist[i]],
            current_view=self.view(c, traj, int(self.t[i]), flip),
            goal_view=goal,
            goal_xy_m=self.goal_xy[i] if m in (4, 5) else None,
            modality=m,
        )

    def target_ids(self, i: int) -> np.ndarray:
        wp = self.waypoints[i] if self.has_wp[i] else None
        return self.token_map.target_ids(str(self.target[i]), wp)

    def __getitem__(self, i: int) -> dict[str, Any]:
        """One example; a frame that cannot be decoded gives ``{"error": one line}`` instead of
        raising, so the trainer reports it as one line naming the frame rather than as a
        DataLoader worker's traceback (``monitor.raise_item_error``)."""
        try:
            return self.example(i)
        except GemNavModelError as exc:
            return {"error": f"{self.manifest} row {i} (sample_id {int(self.sample_id[i])}): {exc}"}

    def example(self, i: int) -> dict[str, torch.Tensor]:
        ex = encode(self.prompt_inputs(i), self.token_map, self.processor, self.target_ids(i))
        ex["is_trajectory"] = torch.tensor(self.target[i] == TARGET_TRAJECTORY)
        ex["waypoints"] = torch.as_tensor(self.waypoints[i], dtype=torch.float32)
        ex["sample_id"] = torch.tensor(int(self.sample_id[i]))
        return ex


def collate_single(batch: list[dict[str, Any]]) -> dict[str, Any]:
    """Batch of one (batch 1 per device): add the batch axis; images stay one row per image.
    An item that failed to load (``{"error": ...}``) passes through unchanged."""
    if len(batch) != 1:
        raise GemNavModelError(
            f"the trainer uses batch 1 per device (accumulate for more), got {len(batch)}"
        )
    ex = batch[0]
    if "error" in ex:
        return ex
    out = {
        k: v.unsqueeze(0) for k, v in ex.items() if k not in ("pixel_values", "image_position_ids")
    }
    out["pixel_values"] = ex["pixel_values"]
    out["image_position_ids"] = ex["image_position_ids"]
    return out


MODEL_INPUTS = (
    "input_ids",
    "attention_mask",
    "mm_token_type_ids",
    "pixel_values",
    "image_position_ids",
)


def model_inputs(
    batch: dict[str, torch.Tensor], device: torch.device | str, dtype: torch.dtype
) -> dict[str, Any]:
    """The tensors the Gemma 4 forward takes, on ``device`` (pixels in the model dtype)."""
    out: dict[str, Any] = {k: batch[k].to(device) for k in MODEL_INPUTS}
    out["pixel_values"] = out["pixel_values"].to(dtype)
    return out
