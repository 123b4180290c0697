"""``gemnav-data export``: a frame store in another toolkit's training layout.

``--format vnt``: visualnav-transformer's layout (GNM, ViNT, NoMaD; OmniVLA reads it too), as
its ``vint_train/data/vint_dataset.py`` reads it::

    DIR/<traj_id>/0.jpg, 1.jpg, ...           frame i of the trajectory (get_data_path)
    DIR/<traj_id>/traj_data.pkl               {"position": float64 (N, 2), "yaw": float64 (N,)}
    DIR/data_splits/train/traj_names.txt      one traj_id a line
    DIR/data_splits/test/traj_names.txt
    DIR/data_config.yaml                      the dataset's entries for VNT's two config files

Positions and yaw are the store's (the odometry frame, ``x_m``, ``y_m``, ``yaw_rad``). Images are
the stored JPEG files, hard-linked (copied where the output is on another filesystem), never
re-encoded unless ``--resize W H`` asks. ``traj_data.pkl`` is the one pickle this toolkit
writes (VNT's loader reads nothing else); nothing here reads a pickle.

The split: ``--manifest`` (each trajectory of the manifest in its ``split``; val -> test), or
``--val-groups`` (a val list file: its source groups -> test), or neither (all in train).

``--format hf``: see :mod:`gemnav_data.export_hf`.

The export is written to a temporary folder beside DIR and renamed into place at the end; an
existing DIR, or one that is or lies inside the frame store, is refused.
"""

from __future__ import annotations

import argparse
import errno
import os
import pickle
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from gemnav_data import splits
from gemnav_data.errors import GemNavDataError
from gemnav_data.framestore import (
    POSES_FILE,
    TMP_PREFIX,
    FrameStore,
    find_store,
    frame_name,
    open_store,
    remove_tree,
)
from gemnav_data.paths import refuse_output_over_inputs

FORMATS = ("vnt", "hf")
TRAJ_DATA = "traj_data.pkl"
SPLITS_DIR = "data_splits"
CONFIG_FILE = "data_config.yaml"
JPEG_QUALITY = 95  # --resize only


def _manifest_corpus(manifest: Path | None) -> str:
    """The corpus a manifest was built from ("" without one): how --frames FRAMES resolves."""
    if manifest is None:
        return ""
    from gemnav_data.manifest import read_meta

    return str(read_meta(manifest).get("frame_store", {}).get("corpus", ""))


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--frames", required=True, help="frame store: FRAMES/<corpus> or FRAMES")
    p.add_argument("--format", required=True, choices=FORMATS,
                   help="vnt: visualnav-transformer (GNM/ViNT/NoMaD) layout; hf: a Hugging Face "
                   "dataset (needs the extra `hf`, and --manifest)")
    p.add_argument("--out", required=True, type=Path, metavar="DIR",
                   help="folder to create (must not exist)")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--manifest", type=Path,
                       help="take trajectories and splits from here (default: every trajectory)")
    which.add_argument("--val-groups", type=Path, metavar="FILE",
                       help="val list (gemnav-data split): its groups go to test (default: none)")
    p.add_argument("--resize", type=int, nargs=2, metavar=("W", "H"),
                   help="re-encode every image at W x H (default: the stored JPEGs as they are)")


def run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if args.resize is not None and not all(1 <= v <= 8192 for v in args.resize):
        raise GemNavDataError(f"--resize {args.resize[0]} {args.resize[1]}: W and H must be in "
                              "[1, 8192] pixels")
    if args.format == "hf" and args.manifest is None:
        raise GemNavDataError("export --format hf: pass --manifest (one row per manifest row)")
    refuse_output_over_inputs(out, [("frame store", args.frames), ("manifest", args.manifest),
                                    ("val list", args.val_groups)])
    store = open_store(find_store(args.frames, _manifest_corpus(args.manifest)))
    check_target(out)
    if args.format == "hf":
        from gemnav_data.export_hf import export_hf

        summary = export_hf(store, args.manifest, out, args.resize)
    else:
        summary = export_vnt(store, out, split_of_trajs(store, args.manifest, args.val_groups),
                             args.resize)
    print(summary)
    return 0


def check_target(out: Path) -> None:
    if out.exists() or out.is_symlink():
        raise GemNavDataError(f"--out {out}: exists already; export writes a new folder: choose "
                              "another --out or remove it")
    if not out.parent.is_dir():
        raise GemNavDataError(f"--out {out}: the folder {out.parent} does not exist; create it")


def split_of_trajs(store: FrameStore, manifest: Path | None,
                   val_groups: Path | None) -> dict[str, str]:
    """traj_id -> "train" | "test" for every trajectory exported, in index order."""
    index = store.index
    if manifest is not None:
        rows = read_manifest_splits(manifest, store)
        return {t: ("test" if rows[t] == "val" else "train")
                for t in index["traj_id"] if t in rows}
    val: set[str] = set()
    if val_groups is not None:
        val = set(splits.read_val_list(val_groups, index["source_group"].astype(str)))
    return {str(t): ("test" if str(g) in val else "train")
            for t, g in zip(index["traj_id"], index["source_group"], strict=True)}


def read_manifest_splits(path: Path, store: FrameStore) -> dict[str, str]:
    """traj_id -> split of a manifest's rows (reads three columns: any list layout is fine)."""
    from gemnav_data.manifest import read_meta

    meta = read_meta(path)
    fs_meta = meta.get("frame_store") or {}
    if fs_meta.get("corpus") not in (None, store.corpus):
        raise GemNavDataError(f"{path}: built from corpus {fs_meta.get('corpus')!r}, not "
                              f"{store.corpus!r} ({store.root}); pass its own frame store")
    try:
        df = pq.read_table(path, columns=["traj_id", "split"]).to_pandas()
    except Exception as exc:  # pyarrow raises several types for a bad file
        raise GemNavDataError(f"{path}: cannot read columns traj_id, split ({exc})") from exc
    pairs = df.drop_duplicates()
    twice = pairs["traj_id"][pairs["traj_id"].duplicated()]
    if len(twice):
        raise GemNavDataError(f"{path}: trajectory {twice.iloc[0]!r} is in two splits; "
                              "rebuild the manifest")
    known = set(store.index["traj_id"])
    lost = sorted(set(pairs["traj_id"]) - known)
    if lost:
        raise GemNavDataError(f"{path}: {len(lost)} trajectories not in the frame store "
                              f"{store.root} (first: {lost[0]}); pass the store it was built from")
    return dict(zip(pairs["traj_id"].astype(str), pairs["split"].astype(str), strict=True))


@dataclass
class _Counts:
    frames: int = 0
    linked: int = 0
    copied: int = 0
    resized: int = 0


def export_vnt(store: FrameStore, out: Path, split_of: dict[str, str],
               resize: tuple[int, int] | None) -> str:
    """Write the VNT layout (module doc); returns the one-line summary."""
    tmp = out.with_name(f"{TMP_PREFIX}{out.name}-{os.getpid()}")
    if tmp.exists():  # left by an earlier run of this process id
        remove_tree(tmp)
    counts = _Counts()
    steps = length = 0.0
    rates: list[float] = []
    try:
        tmp.mkdir()
        for traj_id in split_of:
            poses = _poses(store, traj_id)
            _write_traj(store, traj_id, poses, tmp / traj_id, resize, counts)
            xy = poses["xy"]
            length += float(np.hypot(*np.diff(xy, axis=0).T).sum())
            steps += len(xy) - 1
            t = poses["stamp_ns"]
            if len(t) > 1:
                rates.append((len(t) - 1) / (float(t[-1] - t[0]) / 1e9))
        for name in ("train", "test"):
            (tmp / SPLITS_DIR / name).mkdir(parents=True)
            names = [t for t, s in split_of.items() if s == name]
            (tmp / SPLITS_DIR / name / "traj_names.txt").write_text(
                "".join(f"{t}\n" for t in names))
        spacing = length / steps if steps else 0.0
        rate = float(np.mean(rates)) if rates else 0.0
        (tmp / CONFIG_FILE).write_text(_config_text(store.corpus, out, spacing, rate))
        os.rename(tmp, out)
    except BaseException:
        if tmp.exists():
            remove_tree(tmp)
        raise
    n_test = sum(s == "test" for s in split_of.values())
    how = (f"re-encoded at {resize[0]}x{resize[1]}" if resize else
           f"{counts.linked} hard-linked, {counts.copied} copied")
    return (f"wrote {out}: {len(split_of)} trajectories ({len(split_of) - n_test} train, "
            f"{n_test} test), {counts.frames} frames ({how}); metric_waypoint_spacing "
            f"{spacing:.4f} m at {rate:.2f} Hz; VNT config entries in {out / CONFIG_FILE}")


_POSE_COLUMNS = ["frame", "stamp_ns", "x_m", "y_m", "yaw_rad"]


def _poses(store: FrameStore, traj_id: str) -> dict[str, np.ndarray]:
    """The columns export needs of one poses.parquet, as numpy arrays (pyarrow, no pandas)."""
    path = store.root / traj_id / POSES_FILE
    try:
        t = pq.read_table(path, columns=_POSE_COLUMNS)
    except Exception as exc:  # pyarrow raises several types for a bad file
        raise GemNavDataError(f"{path}: unreadable poses table ({exc}); rerun extract with "
                              "--overwrite") from exc
    col = {c: t.column(c).to_numpy() for c in _POSE_COLUMNS}
    return {"frame": col["frame"].astype(np.int64), "stamp_ns": col["stamp_ns"].astype(np.int64),
            "xy": np.stack([col["x_m"], col["y_m"]], axis=1).astype(np.float64),
            "yaw": col["yaw_rad"].astype(np.float64)}


def _write_traj(store: FrameStore, traj_id: str, poses: dict[str, np.ndarray], folder: Path,
                resize: tuple[int, int] | None, counts: _Counts) -> None:
    folder.mkdir()
    frames = poses["frame"]
    if not np.array_equal(frames, np.arange(len(frames))):
        raise GemNavDataError(f"{store.root / traj_id}: poses.parquet frames are not 0..n-1; "
                              "the store is damaged: rerun extract with --overwrite")
    src_dir, dst_dir = f"{store.root / traj_id}", f"{folder}"  # str paths: pathlib costs more
    for i in range(len(frames)):
        src, dst = f"{src_dir}/{frame_name(i)}", f"{dst_dir}/{i}.jpg"
        if resize is not None:
            Path(dst).write_bytes(_resized(Path(src), resize))
            counts.resized += 1
        else:
            _link_or_copy(src, dst, counts)
        counts.frames += 1
    data = {"position": poses["xy"], "yaw": poses["yaw"]}
    (folder / TRAJ_DATA).write_bytes(pickle.dumps(data, protocol=4))


def _link_or_copy(src: str, dst: str, counts: _Counts) -> None:
    try:
        os.link(src, dst)
        counts.linked += 1
        return
    except FileNotFoundError:
        raise GemNavDataError(f"{src}: frame missing from the store; rerun extract with "
                              "--overwrite") from None
    except OSError as exc:
        if exc.errno not in (errno.EXDEV, errno.EPERM, errno.EMLINK, errno.ENOTSUP):
            raise
    shutil.copyfile(src, dst)  # another filesystem (or no hard links there): a plain copy
    counts.copied += 1


def _resized(src: Path, size: tuple[int, int]) -> bytes:
    import cv2

    img = cv2.imdecode(np.fromfile(src, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise GemNavDataError(f"{src}: not a decodable JPEG; rerun extract with --overwrite")
    small = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise GemNavDataError(f"{src}: JPEG encoding failed at {size}")
    return buf.tobytes()


def _config_text(corpus: str, out: Path, spacing: float, rate: float) -> str:
    root = out.resolve()
    return (
        f"# gemnav-data export of corpus {corpus}: frames at {rate:.3f} Hz on average.\n"
        "# 1) add to visualnav-transformer's train/vint_train/data/data_config.yaml:\n"
        f"{corpus}:\n"
        f"  metric_waypoint_spacing: {spacing:.6f}  # mean distance between consecutive "
        "frames (m)\n"
        "# 2) add under `datasets:` in the training config (e.g. train/config/vint.yaml):\n"
        f"#  {corpus}:\n"
        f"#    data_folder: {root}\n"
        f"#    train: {root / SPLITS_DIR / 'train'}/\n"
        f"#    test: {root / SPLITS_DIR / 'test'}/\n"
        "#    end_slack: 0\n"
        "#    goals_per_obs: 1\n"
        "#    negative_mining: True\n"
    )
