"""The manifest file: schema, versioned metadata, atomic write, checked read.

One Parquet file, one row per sample (columns in docs/DESIGN.md, "Manifest"). File-level
metadata lives under the Parquet key ``gemnav`` as JSON: ``schema_version``, the resolved build
config, the frame store fingerprint and per-stage counts.

Schema version 2 stores ``corpus``, ``split``, ``target`` and ``sampler`` dictionary-encoded
(pandas reads them as categoricals, polars as ``Categorical``); version 1 stored them as plain
strings and is still read. ``waypoints`` / ``goal_xy`` are fixed-size lists (polars:
``Array(Float32, 16)``). :func:`load_manifest` is the analysis reader.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from gemnav_data.errors import GemNavDataError
from gemnav_data.framestore import write_atomic

SCHEMA_VERSION = 2
READABLE_VERSIONS = (1, 2)
META_KEY = b"gemnav"

MODALITY_POSE = 4
MODALITY_EGO_POSE = 5
MODALITY_EGO = 6
MODALITIES = (MODALITY_POSE, MODALITY_EGO_POSE, MODALITY_EGO)
MODALITY_NAMES = {MODALITY_POSE: "pose", MODALITY_EGO_POSE: "ego+pose", MODALITY_EGO: "ego"}
IMAGE_MODALITIES = (MODALITY_EGO_POSE, MODALITY_EGO)

TARGET_TRAJECTORY = "trajectory"
TARGET_REACHED = "goal_reached"
TARGET_UNREACHABLE = "goal_unreachable"
TARGETS = (TARGET_TRAJECTORY, TARGET_REACHED, TARGET_UNREACHABLE)

N_WAYPOINTS = 8
CATEGORY = pa.dictionary(pa.int32(), pa.string())

MANIFEST_SCHEMA = pa.schema(
    [
        ("sample_id", pa.int64()),
        ("corpus", CATEGORY),
        ("traj_id", pa.string()),
        ("split", CATEGORY),
        ("t", pa.int32()),
        ("history", pa.list_(pa.int32())),
        ("goal_traj_id", pa.string()),
        ("goal_t", pa.int32()),
        ("pos_goal_t", pa.int32()),
        ("modality", pa.int8()),
        ("target", CATEGORY),
        ("waypoints", pa.list_(pa.float32(), 2 * N_WAYPOINTS)),
        ("goal_xy", pa.list_(pa.float32(), 2)),
        ("goal_dist_m", pa.float32()),
        ("goal_dyaw_rad", pa.float32()),
        ("flip", pa.bool_()),
        ("sampler", CATEGORY),
        ("eval_subset", pa.bool_()),
    ]
)
COLUMNS = tuple(MANIFEST_SCHEMA.names)


def write_manifest(table: pa.Table, meta: dict[str, Any], path: str | Path,
                   overwrite: bool = False) -> Path:
    """Write a manifest atomically (temporary file, then rename).

    ``meta`` must be JSON-serialisable and free of wall-clock times, so that the same inputs
    and seed give a byte-identical file.
    """
    path = Path(path)
    if path.exists() and not overwrite:
        raise GemNavDataError(f"{path}: already exists; pass --overwrite to replace it")
    if not path.parent.is_dir():
        raise GemNavDataError(f"{path.parent}: output folder does not exist; create it first")
    table = table.select(list(COLUMNS)).cast(MANIFEST_SCHEMA)
    meta = {"schema_version": SCHEMA_VERSION, **meta}
    blob = json.dumps(meta, sort_keys=True, separators=(",", ":"), default=str).encode()
    table = table.replace_schema_metadata({META_KEY: blob})
    # Dictionary-encode the string columns only: float columns (waypoints) gain nothing
    # from a dictionary and it costs a third of the write time.
    strings = [f.name for f in MANIFEST_SCHEMA if f.type in (pa.string(), CATEGORY)]
    try:
        write_atomic(path, lambda tmp: pq.write_table(table, tmp, compression="zstd",
                                                      write_statistics=True,
                                                      use_dictionary=strings))
    except OSError as exc:
        raise GemNavDataError(f"{path}: cannot write ({exc.strerror}); check the path") from exc
    return path


def read_meta(path: str | Path) -> dict[str, Any]:
    """The ``gemnav`` metadata of a manifest; refuses an unknown schema version."""
    path = Path(path)
    if not path.is_file():
        raise GemNavDataError(f"{path}: manifest not found")
    try:
        schema = pq.read_schema(path)
    except Exception as exc:
        raise GemNavDataError(f"{path}: not a readable Parquet file ({exc})") from exc
    raw = (schema.metadata or {}).get(META_KEY)
    if raw is None:
        raise GemNavDataError(f"{path}: no 'gemnav' metadata; not a GemNav manifest")
    try:
        meta: dict[str, Any] = json.loads(raw)
    except ValueError as exc:  # JSONDecodeError and UnicodeDecodeError included
        raise GemNavDataError(f"{path}: damaged 'gemnav' metadata (not JSON: {exc}); "
                              "rebuild the manifest with `gemnav-data build`") from None
    if not isinstance(meta, dict):
        raise GemNavDataError(f"{path}: damaged 'gemnav' metadata (a JSON "
                              f"{type(meta).__name__}, not an object); rebuild the manifest")
    version = meta.get("schema_version")
    if version not in READABLE_VERSIONS:
        raise GemNavDataError(
            f"{path}: manifest schema_version {version!r}, this toolkit reads versions "
            f"{', '.join(map(str, READABLE_VERSIONS))}; rebuild it with `gemnav-data build` "
            "or use a matching toolkit"
        )
    return meta


def read_table(path: str | Path) -> tuple[pa.Table, dict[str, Any]]:
    """The manifest as an Arrow table in the current schema (any readable version)."""
    meta = read_meta(path)
    table, problems = conform(pq.read_table(path))
    if problems:
        raise GemNavDataError(f"{path}: not a GemNav manifest table: " + "; ".join(problems))
    return table, meta


def read_manifest(path: str | Path) -> tuple[pd.DataFrame, dict[str, Any]]:
    """Load a manifest into pandas (list columns as numpy arrays) and its metadata."""
    table, meta = read_table(path)
    return table.to_pandas(), meta


# --- schema comparison: what a pandas round trip may change and what it may not --------------


def _same_kind(got: pa.DataType, want: pa.DataType) -> bool:
    """Equal up to representation: string / large_string / dictionary of strings; list /
    large_list / fixed-size list of the same item type."""
    def text(t: pa.DataType) -> bool:
        if pa.types.is_dictionary(t):
            return text(t.value_type)
        return bool(pa.types.is_string(t) or pa.types.is_large_string(t))

    def listy(t: pa.DataType) -> bool:
        return bool(pa.types.is_list(t) or pa.types.is_large_list(t)
                    or pa.types.is_fixed_size_list(t))

    if text(want):
        return text(got)
    if listy(want):
        return listy(got) and _same_kind(got.value_type, want.value_type)
    return bool(got == want)


def schema_problems(schema: pa.Schema) -> list[str]:
    """How ``schema`` differs from MANIFEST_SCHEMA beyond representation; [] when it does not.

    Each problem names the column, what it holds and what the manifest needs.
    """
    problems = []
    names = set(schema.names)
    missing = [c for c in COLUMNS if c not in names]
    if missing:
        problems.append(f"missing columns {missing}")
    extra = [c for c in schema.names if c not in COLUMNS]
    if extra:
        problems.append(f"columns not in a manifest {extra} (a pandas index? write with "
                        "index=False / from_pandas(preserve_index=False))")
    for want in MANIFEST_SCHEMA:
        if want.name in names:
            got = schema.field(want.name).type
            if not _same_kind(got, want.type):
                problems.append(f"{want.name}: {got}, expected {want.type}")
    return problems


def conform(table: pa.Table) -> tuple[pa.Table, list[str]]:
    """``table`` in MANIFEST_SCHEMA's exact types (columns in order, metadata kept) and [],
    or the table unchanged and the problems (see :func:`schema_problems`)."""
    problems = schema_problems(table.schema)
    if problems:
        return table, problems
    cols = []
    for want in MANIFEST_SCHEMA:
        col = table.column(want.name)
        if col.type != want.type:
            try:
                if pa.types.is_dictionary(col.type):
                    col = col.cast(col.type.value_type)
                if pa.types.is_fixed_size_list(want.type) and not pa.types.is_fixed_size_list(
                    col.type
                ):
                    col = _to_fixed(col, want.type)
                col = col.cast(want.type)
            except (pa.ArrowInvalid, pa.ArrowNotImplementedError) as exc:
                return table, [f"{want.name}: {col.type} does not convert to {want.type} "
                               f"({exc})"]
        cols.append(col)
    out = pa.Table.from_arrays(cols, schema=MANIFEST_SCHEMA)
    return out.replace_schema_metadata(table.schema.metadata), []


def _to_fixed(col: pa.ChunkedArray, want: pa.DataType) -> pa.ChunkedArray:
    """A variable-length list column as a fixed-size one; every non-null row must have
    ``want.list_size`` items."""
    arr = col.combine_chunks()
    lengths = pc.list_value_length(arr).to_numpy(zero_copy_only=False)
    valid = arr.is_valid().to_numpy(zero_copy_only=False)
    bad = valid & (lengths != want.list_size)
    if bad.any():
        raise pa.ArrowInvalid(
            f"{int(bad.sum())} rows do not have {want.list_size} values "
            f"(first: row {int(np.flatnonzero(bad)[0])})"
        )
    arr = arr.fill_null(pa.scalar([0] * want.list_size, arr.type)) if not valid.all() else arr
    values = pc.list_flatten(arr).cast(want.value_type)
    fixed = pa.FixedSizeListArray.from_arrays(values, want.list_size,
                                              mask=pa.array(~valid))
    return pa.chunked_array([fixed])


# --- the analysis reader ------------------------------------------------------------------------


def load_manifest(path: str | Path, frames: str | Path | None = None) -> pd.DataFrame:
    """A manifest as a pandas DataFrame for analysis (any readable schema version).

    - ``modality`` is a categorical of names (``pose``, ``ego+pose``, ``ego``); the OmniVLA
      id stays in ``modality_id``. ``target``, ``split``, ``corpus`` and ``sampler`` are
      categoricals with every valid value as a category.
    - ``waypoints`` holds an (8, 2) float32 array per row (x forward, y left, metres), NaN
      where a stop row has none, so ``np.stack(df.waypoints)`` is (n, 8, 2) after any filter;
      ``goal_xy`` holds a (2,) array per row.
    - ``image``, ``goal_image`` (str) and ``history_images`` (list of str) are the JPEG paths
      of the row's current, goal and history frames: under ``frames`` (the corpus folder or
      the folder above it) when given, else relative to the frame-store root (the folder
      above ``<corpus>/``). A flipped row's images are to be mirrored (``flip``).
    - ``df.attrs["gemnav"]`` is the metadata (see :func:`read_meta`).
    """
    table, meta = read_table(path)
    df = table.to_pandas()
    n = len(df)
    df["modality_id"] = df["modality"].astype(np.int8)
    df["modality"] = pd.Categorical(df["modality_id"].map(MODALITY_NAMES),
                                    categories=[MODALITY_NAMES[m] for m in MODALITIES])
    df["target"] = pd.Categorical(df["target"].astype(str), categories=list(TARGETS))
    df["split"] = pd.Categorical(df["split"].astype(str), categories=["train", "val"])
    nan8 = np.full((N_WAYPOINTS, 2), np.nan, dtype=np.float32)
    wp = np.stack([nan8 if w is None else np.asarray(w, np.float32).reshape(N_WAYPOINTS, 2)
                   for w in df["waypoints"]]) if n else np.zeros((0, N_WAYPOINTS, 2), np.float32)
    df["waypoints"] = list(wp)
    df["goal_xy"] = [np.asarray(g, np.float32) for g in df["goal_xy"]]
    base = _frames_base(frames, str(df["corpus"].iloc[0]) if n else "") if frames else None
    prefix = (str(base) + "/") if base is not None else ""
    corpus = df["corpus"].astype(str) + "/" if base is None else ""

    def paths(traj: pd.Series, t: pd.Series) -> pd.Series:
        return prefix + corpus + traj.astype(str) + "/frames/" + t.map("{:06d}.jpg".format)

    df["image"] = paths(df["traj_id"], df["t"])
    df["goal_image"] = paths(df["goal_traj_id"], df["goal_t"])
    stem = prefix + corpus + df["traj_id"].astype(str) + "/frames/"
    df["history_images"] = [[f"{s}{k:06d}.jpg" for k in h]
                            for s, h in zip(stem, df["history"], strict=True)]
    df.attrs["gemnav"] = meta
    return df


def _frames_base(frames: str | Path, corpus: str) -> Path:
    """The corpus folder named by ``frames`` (itself or ``frames/<corpus>``)."""
    from gemnav_data.framestore import find_store

    return find_store(frames, corpus)
