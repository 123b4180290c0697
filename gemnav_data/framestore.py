"""The frame store: synchronised images and poses, one folder per trajectory.

Layout (docs/DESIGN.md, "Frame store")::

    <frames>/<corpus>/index.parquet              one row per trajectory
    <frames>/<corpus>/<traj_id>/poses.parquet    one row per frame, frame = 0..n-1
    <frames>/<corpus>/<traj_id>/frames/000000.jpg

A trajectory is written to ``.tmp-<traj_id>-<pid>`` beside its final place and renamed when
complete, so a folder named like a trajectory is always whole. The index is written last,
through a temporary file and a rename.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from gemnav_data.errors import GemNavDataError, write_failure

INDEX_FILE = "index.parquet"
POSES_FILE = "poses.parquet"
FRAMES_DIR = "frames"
REPORT_FILE = "extract_report.json"
TMP_PREFIX = ".tmp-"

POSE_SCHEMA = pa.schema(
    [
        ("frame", pa.int32()),
        ("stamp_ns", pa.int64()),
        ("x_m", pa.float64()),
        ("y_m", pa.float64()),
        ("z_m", pa.float64()),
        ("roll_rad", pa.float64()),
        ("pitch_rad", pa.float64()),
        ("yaw_rad", pa.float64()),
        ("qx", pa.float64()),
        ("qy", pa.float64()),
        ("qz", pa.float64()),
        ("qw", pa.float64()),
        ("image", pa.string()),
        ("width", pa.int32()),
        ("height", pa.int32()),
    ]
)

# Columns every index row has; extraction settings are further columns.
INDEX_COLUMNS = (
    "traj_id", "source", "source_group", "robot", "n_frames", "duration_s",
    "path_length_m", "rate_hz",
)


def frame_name(frame: int) -> str:
    """Image path of a frame, relative to its trajectory folder."""
    return f"{FRAMES_DIR}/{frame:06d}.jpg"


@dataclass(frozen=True)
class FrameStore:
    """A read handle on one corpus folder of a frame store."""

    root: Path
    index: pd.DataFrame

    @property
    def corpus(self) -> str:
        return self.root.name

    def traj_dir(self, traj_id: str) -> Path:
        return self.root / traj_id

    def poses(self, traj_id: str) -> pd.DataFrame:
        """The poses table of one trajectory."""
        return read_poses(self.root, traj_id)

    def image_path(self, traj_id: str, frame: int) -> Path:
        return self.root / traj_id / frame_name(frame)

    def fingerprint(self) -> str:
        """A digest of the index (trajectories, sources, frame counts, settings)."""
        return index_fingerprint(self.index)


def find_store(frames: str | Path, corpus: str) -> Path:
    """The corpus folder a ``--frames`` value names: the folder itself when it holds
    ``index.parquet``, else ``frames/<corpus>``; every command accepts either."""
    frames = Path(frames)
    if (frames / INDEX_FILE).is_file() or not corpus:
        return frames
    if (frames / corpus).is_dir():
        return frames / corpus
    if frames.is_dir() and frames.name == corpus:
        return frames  # open_store says what it lacks
    raise GemNavDataError(
        f"{frames}: frame store not found for corpus {corpus!r}: neither {frames / INDEX_FILE} "
        f"nor {frames / corpus / INDEX_FILE} exists; pass the folder that `gemnav-data extract "
        f"--out FRAMES` wrote (FRAMES or FRAMES/{corpus}; `make manifests` writes "
        "data/synth/frames for the synthetic corpus)"
    )


def open_store(root: str | Path) -> FrameStore:
    """Open ``<frames>/<corpus>``; a clear error if it is missing or half-written."""
    root = Path(root)
    index_path = root / INDEX_FILE
    if not root.is_dir():
        raise GemNavDataError(
            f"{root}: frame store not found; "
            f"run `gemnav-data extract ... --out {root.parent}` first"
        )
    if not index_path.is_file():
        partial = [p.name for p in root.iterdir() if p.name.startswith(TMP_PREFIX)]
        hint = f" (it holds unfinished {partial[:3]})" if partial else ""
        raise GemNavDataError(
            f"{root}: no {INDEX_FILE}{hint}: the extract that wrote it did not finish; "
            "rerun `gemnav-data extract` into the same --out to complete it"
        )
    try:
        index = pd.read_parquet(index_path)
    except Exception as exc:  # pyarrow raises several types for a bad file
        raise GemNavDataError(
            f"{index_path}: unreadable ({exc}); rerun extract with --overwrite"
        ) from exc
    missing = [c for c in INDEX_COLUMNS if c not in index.columns]
    if missing:
        raise GemNavDataError(f"{index_path}: missing columns {missing}; not a GemNav frame store")
    problem = _index_problem(index)
    if problem:
        raise GemNavDataError(f"{index_path}: {problem}; the store is damaged: rerun extract "
                              "with --overwrite")
    lost = [t for t in index["traj_id"] if not (root / t / POSES_FILE).is_file()]
    if lost:
        raise GemNavDataError(
            f"{root}: {len(lost)} trajectories listed in {INDEX_FILE} have no {POSES_FILE} "
            f"(first: {lost[0]}); the store was moved or damaged: rerun extract with --overwrite"
        )
    return FrameStore(root=root, index=index)


_TRAJ_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")
_NUMERIC_COLUMNS = ("n_frames", "duration_s", "path_length_m", "rate_hz")


def _index_problem(index: pd.DataFrame) -> str:
    """What is wrong with an index's columns (types, trajectory names), or ""."""
    for col in ("traj_id", "source", "source_group", "robot"):
        if not all(isinstance(v, str) for v in index[col]):
            return f"column {col!r} must hold strings"
    for col in _NUMERIC_COLUMNS:
        if not pd.api.types.is_numeric_dtype(index[col]) or pd.api.types.is_bool_dtype(
                index[col]):
            return f"column {col!r} must be numeric, not {index[col].dtype}"
    if not pd.api.types.is_integer_dtype(index["n_frames"]):
        return f"column 'n_frames' must be integer, not {index['n_frames'].dtype}"
    # a trajectory is a folder of the store: a name like ../x would read outside it
    bad = [t for t in index["traj_id"] if not _TRAJ_ID.fullmatch(t)]
    if bad:
        return f"column 'traj_id' holds {bad[0]!r}, not a trajectory folder name"
    repeated = index["traj_id"][index["traj_id"].duplicated()]
    if len(repeated):
        return f"column 'traj_id' repeats {repeated.iloc[0]!r}"
    return ""


def read_poses(root: str | Path, traj_id: str) -> pd.DataFrame:
    path = Path(root) / traj_id / POSES_FILE
    try:
        return pd.read_parquet(path)
    except FileNotFoundError as exc:
        raise GemNavDataError(f"{path}: missing; the frame store is incomplete") from exc


def index_fingerprint(index: pd.DataFrame) -> str:
    cols = [c for c in index.columns if c in INDEX_COLUMNS]
    rows = index[cols].sort_values("traj_id").to_dict(orient="records")
    blob = json.dumps(rows, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def poses_table(
    stamp_ns: np.ndarray, xyz_m: np.ndarray, quat_xyzw: np.ndarray, rpy_rad: np.ndarray,
    width: np.ndarray, height: np.ndarray,
) -> pa.Table:
    """Build a poses table (frames numbered 0..n-1) from per-frame arrays."""
    n = len(stamp_ns)
    frames = np.arange(n, dtype=np.int32)
    cols: dict[str, Any] = {
        "frame": frames,
        "stamp_ns": np.asarray(stamp_ns, dtype=np.int64),
        "x_m": xyz_m[:, 0], "y_m": xyz_m[:, 1], "z_m": xyz_m[:, 2],
        "roll_rad": rpy_rad[:, 0], "pitch_rad": rpy_rad[:, 1], "yaw_rad": rpy_rad[:, 2],
        "qx": quat_xyzw[:, 0], "qy": quat_xyzw[:, 1], "qz": quat_xyzw[:, 2], "qw": quat_xyzw[:, 3],
        "image": [frame_name(int(i)) for i in frames],
        "width": np.asarray(width, dtype=np.int32), "height": np.asarray(height, dtype=np.int32),
    }
    return pa.table(cols, schema=POSE_SCHEMA)


def write_atomic(path: Path, write: Callable[[Path], object]) -> None:
    """``write(tmp)`` to a temporary name beside ``path``, then rename it into place.

    Every output of the toolkit goes through here, so none is ever left half-written; the
    temporary file is removed if ``write`` fails, and an OSError becomes a one-line
    GemNavDataError naming ``path`` and the cause (exit status 1).
    """
    tmp = path.with_name(f"{TMP_PREFIX}{path.name}.{os.getpid()}")
    try:
        write(tmp)
        os.replace(tmp, path)
    except OSError as exc:  # full disk, ulimit -f, no permission: one line naming the file
        raise write_failure(path, exc) from exc
    finally:
        tmp.unlink(missing_ok=True)


def write_table_atomic(table: pa.Table, path: Path) -> None:
    """Write a Parquet file through a temporary name and a rename."""
    write_atomic(path, lambda tmp: pq.write_table(table, tmp, compression="zstd"))


def write_json_atomic(obj: Any, path: Path) -> None:
    text = json.dumps(obj, indent=2, sort_keys=True, default=str) + "\n"
    write_atomic(path, lambda tmp: tmp.write_text(text))


def read_json_object(path: str | os.PathLike[str], fix: str) -> dict[str, Any]:
    """A JSON object from ``path``; a damaged or foreign file is one error naming it and ``fix``."""
    try:
        obj = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise GemNavDataError(f"{path}: cannot be read as JSON ({exc}); {fix}") from exc
    if not isinstance(obj, dict):
        raise GemNavDataError(f"{path}: holds a JSON {type(obj).__name__}, not an object; {fix}")
    return obj


def remove_tree(path: Path) -> None:
    shutil.rmtree(path, ignore_errors=True)
