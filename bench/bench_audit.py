"""Benchmark: `gemnav-data audit` on a SCAND-scale frame store (300k frames).

    python bench/bench_audit.py [--frames 300000] [--bags 138] [--unique 60] [--workers 2]
                                [--keep DIR]

The store: ``--bags`` bags (SCAND: 138), one trajectory each, ``--frames`` frames in all, at
20 Hz with walking poses. Every frame is a real 1280x720 JPEG (SCAND's Spot camera; quality
85, smoothed colour noise plus fine grain: ~170 KB, more entropy than most camera frames, so
decoding is if anything slower than SCAND's). Writing 300k distinct files would take tens of
GB, so each bag has ``--unique`` distinct JPEGs, hard-linked in turn to fill its frames: the
audit still reads and byte-hashes every frame and decodes every frame it samples (nothing is
cached by content), so read and decode costs are honest; only the page cache is kinder than
a cold disk. A manifest is built on it (bag split, val_frac 0.1)
and the whole audit is timed (``audit_chain``: list, read + byte hash of every frame, reduced
decode + pHash of one frame per 0.2 s, nearest-neighbour search, duplicates, poses).

Because frames repeat within a bag, the audit's search sees few distinct train codes; the
bench therefore also times the search at full scale with all-distinct codes (the audit's own
query and base codes, each base code with 1-3 random bits flipped): that is the worst case of
a real store, and the table adds it to the rest of the audit as the estimate for SCAND.
Target: < 5 minutes on 2 cores.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from manifest_fixtures import walk

from gemnav_data import audit, phash
from gemnav_data.framestore import (
    FRAMES_DIR,
    INDEX_FILE,
    POSES_FILE,
    frame_name,
    poses_table,
    write_table_atomic,
)
from gemnav_data.geometry import rpy_to_quat


def _jpeg(rng: np.random.Generator, w: int, h: int, grain: np.ndarray) -> bytes:
    """Smoothed colour noise (the scene) plus a randomly shifted grain field (texture)."""
    base = cv2.resize(rng.integers(0, 256, (h // 16, w // 16, 3), dtype=np.uint8), (w, h),
                      interpolation=cv2.INTER_CUBIC)
    dy, dx = (int(v) for v in rng.integers(0, 64, 2))
    img = cv2.add(base, np.roll(grain, (dy, dx), axis=(0, 1)))
    return bytes(cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 85])[1].tobytes())


def make_store(root: Path, n_frames: int, n_bags: int, unique: int) -> dict[str, float]:
    rng = np.random.default_rng(0)
    root.mkdir(parents=True)
    per = np.full(n_bags, n_frames // n_bags)
    per[: n_frames - per.sum()] += 1
    rows, sizes = [], []
    grain = rng.integers(0, 8, (720, 1280, 3), dtype=np.uint8)
    for b in range(n_bags):
        robot, (w, h) = ("jackal" if b % 5 == 4 else "spot"), (1280, 720)
        name = f"bench_{robot}_{b:03d}"
        traj = f"{name}_000"
        n = int(per[b])
        x, y, yaw = walk(rng, n)
        stamp = (np.arange(n) * 50_000_000).astype(np.int64) + 1_000_000_000
        table = poses_table(stamp, np.stack([x, y, np.zeros(n)], axis=1),
                            rpy_to_quat(0.0, 0.0, yaw),
                            np.stack([np.zeros(n), np.zeros(n), yaw], axis=1),
                            np.full(n, w), np.full(n, h))
        (root / traj / FRAMES_DIR).mkdir(parents=True)
        write_table_atomic(table, root / traj / POSES_FILE)
        pool = []
        for u in range(min(unique, n)):
            data = _jpeg(rng, w, h, grain)
            sizes.append(len(data))
            p = root / traj / frame_name(u)
            p.write_bytes(data)
            pool.append(p)
        for f in range(len(pool), n):
            os.link(pool[f % len(pool)], root / traj / frame_name(f))
        rows.append({"traj_id": traj, "source": f"{name}.bag", "source_group": name,
                     "robot": robot, "n_frames": n, "duration_s": n / 20.0,
                     "path_length_m": float(np.hypot(np.diff(x), np.diff(y)).sum()),
                     "rate_hz": 20.0})
    pd.DataFrame(rows).to_parquet(root / INDEX_FILE)
    return {"jpeg_kb_mean": float(np.mean(sizes)) / 1024, "jpeg_kb_max": max(sizes) / 1024}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300_000)
    ap.add_argument("--bags", type=int, default=138)
    ap.add_argument("--unique", type=int, default=20, help="distinct JPEGs per bag")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--keep", help="folder to keep (and reuse) the store in")
    args = ap.parse_args()
    tmp = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="bench_audit_"))
    store = tmp / "scand"
    t0 = time.perf_counter()
    facts = {}
    if not (store / INDEX_FILE).is_file():
        facts = make_store(store, args.frames, args.bags, args.unique)
    t_make = time.perf_counter() - t0
    from gemnav_data.cli import main as cli
    manifest = tmp / "m.parquet"
    if cli(["build", "--frames", str(store), "--out", str(manifest), "--overwrite", "--quiet",
            "--profile", "scand", "--val-frac", "0.1", "--split-by", "bag"]) != 0:
        raise SystemExit("build failed")

    timed: dict[str, float] = {"hash_files": 0.0, "nearest": 0.0}
    captured: dict[str, np.ndarray] = {}
    real_hash, real_nearest = phash.hash_files, phash.nearest

    def hash_files(*a, **k):  # type: ignore[no-untyped-def]
        s = time.perf_counter()
        out = real_hash(*a, **k)
        timed["hash_files"] += time.perf_counter() - s
        return out

    def nearest(q, b, *a, **k):  # type: ignore[no-untyped-def]
        s = time.perf_counter()
        out = real_nearest(q, b, *a, **k)
        timed["nearest"] += time.perf_counter() - s
        captured["q"], captured["b"] = q, b
        return out

    phash.hash_files, phash.nearest = hash_files, nearest
    s, cpu = time.perf_counter(), time.process_time()
    chain = audit.load_chains([str(manifest)], str(store))[0]
    report = audit.audit_chain(chain, audit.NEAR_DISTANCE, 0.0, args.workers)
    t_audit, cpu_audit = time.perf_counter() - s, time.process_time() - cpu
    phash.hash_files, phash.nearest = real_hash, real_nearest

    rng = np.random.default_rng(1)
    q, b = captured["q"], captured["b"]
    flips = np.zeros(b.size, np.uint64)
    for _ in range(3):
        flips |= np.left_shift(np.uint64(1), rng.integers(0, 64, b.size).astype(np.uint64))
    distinct = b ^ flips
    s, cpu = time.perf_counter(), time.process_time()
    real_nearest(q, distinct, args.workers)
    t_worst, cpu_worst = time.perf_counter() - s, time.process_time() - cpu
    n_distinct = np.unique(distinct).size
    rest = t_audit - timed["hash_files"] - timed["nearest"]
    print(f"store: {report['frames']} frames, {args.bags} bags, {tmp} (made in {t_make:.0f} s; "
          f"{facts or 'reused'}); workers {args.workers}; cores {os.cpu_count()}")
    print(f"{'stage':<58}{'seconds':>9}")
    rows = [(f"read + byte hash all, decode + pHash {report['hashed_frames']} frames",
             timed["hash_files"]),
            (f"search in the audit ({q.size} val x {np.unique(b).size} distinct train codes)",
             timed["nearest"]),
            ("list, duplicates, poses, report", rest),
            ("audit total (this store)", t_audit),
            (f"search, all-distinct codes ({q.size} x {n_distinct})", t_worst),
            ("estimate for SCAND (total - audit search + distinct search)",
             t_audit - timed["nearest"] + t_worst)]
    for name, sec in rows:
        print(f"{name:<58}{sec:>9.1f}")
    print(f"CPU seconds (all threads): audit {cpu_audit:.1f}, distinct search {cpu_worst:.1f}; "
          f"on {args.workers} otherwise idle cores the estimate would be about "
          f"{(cpu_audit + cpu_worst) / args.workers:.0f} s wall; load average "
          f"{os.getloadavg()[0]:.1f} at the end")
    print(f"target < 300 s; verdict of the bench store: {report['verdict']}")
    if not args.keep:
        shutil.rmtree(tmp)


if __name__ == "__main__":
    main()
