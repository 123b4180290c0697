"""``gemnav-data export --format hf``: a manifest as a Hugging Face dataset (extra ``hf``).

Written with ``datasets`` itself (``DatasetDict.save_to_disk``; read back with
``datasets.load_from_disk``): one split per manifest ``split`` (``train``, ``val``), one row per
manifest row, every manifest column kept, plus the images embedded (the stored JPEG bytes,
never re-encoded unless ``--resize``):

- ``current``: ``Image``, frame ``t`` of ``traj_id``;
- ``history_images``: a list of ``Image``, the frames of ``history`` (oldest first);
- ``goal``: ``Image``, frame ``goal_t`` of ``goal_traj_id`` for the image modalities (ego+pose,
  ego); None for the pose modality, whose goal is given as a position only.

``modality`` and ``target`` are ``ClassLabel`` (names ``pose``, ``ego+pose``, ``ego`` for the
identifiers 4, 5, 6; ``trajectory``, ``goal_reached``, ``goal_unreachable``). ``flip`` rows
embed the stored (unmirrored) image: a reader mirrors it, as the training loader does.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq

from gemnav_data.errors import GemNavDataError
from gemnav_data.framestore import TMP_PREFIX, FrameStore, frame_name, remove_tree
from gemnav_data.manifest import (
    IMAGE_MODALITIES,
    MODALITIES,
    MODALITY_NAMES,
    N_WAYPOINTS,
    TARGETS,
    read_meta,
)

MODALITY_LABELS = [MODALITY_NAMES[m] for m in MODALITIES]


def _datasets() -> Any:
    try:
        import datasets
    except ImportError:
        raise GemNavDataError(
            "export --format hf needs the `datasets` library: pip install 'gemnav[hf]' "
            "(or pip install datasets)") from None
    return datasets


def features() -> Any:
    ds = _datasets()
    v, seq = ds.Value, ds.List
    return ds.Features({
        "sample_id": v("int64"), "corpus": v("string"), "traj_id": v("string"),
        "t": v("int32"), "history": seq(v("int32")), "goal_traj_id": v("string"),
        "goal_t": v("int32"), "pos_goal_t": v("int32"),
        "modality": ds.ClassLabel(names=MODALITY_LABELS),
        "target": ds.ClassLabel(names=list(TARGETS)),
        "waypoints": seq(v("float32"), length=2 * N_WAYPOINTS),
        "goal_xy": seq(v("float32"), length=2),
        "goal_dist_m": v("float32"), "goal_dyaw_rad": v("float32"), "flip": v("bool"),
        "sampler": v("string"), "eval_subset": v("bool"),
        "current": ds.Image(), "history_images": seq(ds.Image()), "goal": ds.Image(),
    })


def _rows(manifest: str, split: str, store_root: str,
          resize: tuple[int, int] | None) -> Any:
    """The rows of one split, images read from the store (a generator for from_generator)."""
    from gemnav_data.export import _resized

    def image(traj: str, t: int) -> dict[str, Any]:
        path = Path(store_root) / traj / frame_name(int(t))
        try:
            data = _resized(path, resize) if resize else path.read_bytes()
        except FileNotFoundError:
            raise GemNavDataError(f"{path}: frame missing from the store; rerun extract "
                                  "with --overwrite") from None
        return {"bytes": data, "path": None}

    pf = pq.ParquetFile(manifest)
    names = [n for n in features() if n not in ("current", "history_images", "goal")]
    for batch in pf.iter_batches(batch_size=1024, columns=[*names, "split"]):
        for r in batch.to_pylist():
            if r["split"] != split:
                continue
            m = r["modality"]
            r.pop("split")
            r["modality"] = MODALITIES.index(m)
            r["target"] = TARGETS.index(r["target"])
            r["current"] = image(r["traj_id"], r["t"])
            r["history_images"] = [image(r["traj_id"], h) for h in r["history"]]
            r["goal"] = image(r["goal_traj_id"], r["goal_t"]) if m in IMAGE_MODALITIES else None
            yield r


def export_hf(store: FrameStore, manifest: Path, out: Path,
              resize: tuple[int, int] | None) -> str:
    """Write the dataset (module doc) to ``out`` via a temporary folder; the summary line."""
    ds = _datasets()
    meta = read_meta(manifest)
    corpus = (meta.get("frame_store") or {}).get("corpus")
    if corpus not in (None, store.corpus):
        raise GemNavDataError(f"{manifest}: built from corpus {corpus!r}, not {store.corpus!r} "
                              f"({store.root}); pass its own frame store")
    try:
        cols = pq.read_table(manifest, columns=["traj_id", "goal_traj_id", "split", "modality",
                                                "target"]).to_pandas()
    except Exception as exc:  # pyarrow raises several types for a bad file
        raise GemNavDataError(f"{manifest}: not a readable manifest ({exc})") from exc
    bad_m = sorted(set(cols["modality"].tolist()) - set(MODALITIES))
    bad_t = sorted(set(cols["target"].tolist()) - set(TARGETS))
    lost = sorted((set(cols["traj_id"]) | set(cols["goal_traj_id"])) - set(store.index["traj_id"]))
    if bad_m or bad_t or lost:
        why = [f"modality {bad_m} not in {list(MODALITIES)}" if bad_m else "",
               f"target {bad_t} not in {list(TARGETS)}" if bad_t else "",
               f"{len(lost)} trajectories not in {store.root} (first {lost[0]})" if lost else ""]
        raise GemNavDataError(f"{manifest}: {'; '.join(w for w in why if w)}; rebuild it from "
                              "this frame store")
    split_names = sorted(set(cols["split"].astype(str)), key=lambda s: (s != "train", s))
    tmp = out.with_name(f"{TMP_PREFIX}{out.name}-{os.getpid()}")
    cache = out.with_name(f"{TMP_PREFIX}{out.name}-cache-{os.getpid()}")
    ds.disable_progress_bars()
    try:
        parts = {
            s: ds.Dataset.from_generator(
                _rows, features=features(), cache_dir=str(cache),
                gen_kwargs={"manifest": str(manifest), "split": s,
                            "store_root": str(store.root), "resize": resize})
            for s in split_names
        }
        ds.DatasetDict(parts).save_to_disk(str(tmp))
        os.rename(tmp, out)
    except ds.exceptions.DatasetGenerationError as exc:  # our own message, if it was ours
        remove_tree(tmp)
        cause = exc.__cause__
        if isinstance(cause, GemNavDataError):
            raise cause from None
        raise
    except BaseException:
        remove_tree(tmp)
        raise
    finally:
        remove_tree(cache)
    counts = ", ".join(f"{s} {len(parts[s])}" for s in split_names)
    n_rows = sum(len(parts[s]) for s in split_names)
    return (f"wrote {out}: Hugging Face dataset, {n_rows} rows ({counts}); "
            f"read it with datasets.load_from_disk({str(out)!r})")
