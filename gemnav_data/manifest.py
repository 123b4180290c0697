"""The manifest file: schema, versioned metadata, atomic write, checked read.

One Parquet file, one row per sample (columns in docs/DESIGN.md, "Manifest"). File-level
metadata lives under the Parquet key ``gemnav`` as JSON: ``schema_version``, the resolved build
config, the frame store fingerprint and per-stage counts.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from gemnav_data.errors import GemNavDataError
from gemnav_data.framestore import write_atomic

SCHEMA_VERSION = 1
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

MANIFEST_SCHEMA = pa.schema(
    [
        ("sample_id", pa.int64()),
        ("corpus", pa.string()),
        ("traj_id", pa.string()),
        ("split", pa.string()),
        ("t", pa.int32()),
        ("history", pa.list_(pa.int32())),
        ("goal_traj_id", pa.string()),
        ("goal_t", pa.int32()),
        ("pos_goal_t", pa.int32()),
        ("modality", pa.int8()),
        ("target", pa.string()),
        ("waypoints", pa.list_(pa.float32(), 2 * N_WAYPOINTS)),
        ("goal_xy", pa.list_(pa.float32(), 2)),
        ("goal_dist_m", pa.float32()),
        ("goal_dyaw_rad", pa.float32()),
        ("flip", pa.bool_()),
        ("sampler", pa.string()),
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
    strings = [f.name for f in MANIFEST_SCHEMA if f.type == pa.string()]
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
    if version != SCHEMA_VERSION:
        raise GemNavDataError(
            f"{path}: manifest schema_version {version!r}, this toolkit reads version "
            f"{SCHEMA_VERSION}; rebuild it with `gemnav-data build` or use a matching toolkit"
        )
    return meta


def read_manifest(path: str | Path) -> tuple[pd.DataFrame, dict[str, Any]]:
    """Load a manifest into pandas (list columns as numpy arrays) and its metadata."""
    meta = read_meta(path)
    df = pq.read_table(path).to_pandas()
    return df, meta
