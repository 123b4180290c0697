"""Measure the audit's near-duplicate threshold on a frame store (run on demand).

    .venv/bin/python bench/phash_threshold.py FRAMES/scand

Same place: Hamming distances between frames k apart in one trajectory (k frames at the
store's rate: a second recording passing the same spot is at least this close). Different
place: each frame's distance to its nearest frame of ANOTHER bag (what the audit thresholds:
in the synthetic corpus every bag is its own world). Prints quantiles of both; a threshold
belongs below the different-place minimum and above most same-place distances.
"""

from __future__ import annotations

import sys

import numpy as np
import pyarrow.parquet as pq

from gemnav_data import phash
from gemnav_data.audit import NEAR_DISTANCE
from gemnav_data.framestore import POSES_FILE, frame_name, open_store


def main(root: str) -> None:
    store = open_store(root)
    paths, flags, traj, bag = [], [], [], []
    trajs = list(store.index["traj_id"])
    bags = {str(g): i for i, g in enumerate(sorted(set(store.index["source_group"])))}
    for i, (t, g) in enumerate(zip(trajs, store.index["source_group"], strict=True)):
        tab = pq.read_table(store.root / t / POSES_FILE, columns=["width", "height"])
        flag = phash.reduce_flag(int(tab.column("width")[0].as_py()),
                                 int(tab.column("height")[0].as_py()))
        paths += [store.root / t / frame_name(f) for f in range(tab.num_rows)]
        flags += [flag] * tab.num_rows
        traj += [i] * tab.num_rows
        bag += [bags[str(g)]] * tab.num_rows
    fh = phash.hash_files(paths, flags)
    tr, bg = np.array(traj), np.array(bag)
    qs = (0.0, 0.01, 0.05, 0.5, 0.95, 0.99, 1.0)
    print(f"{len(paths)} frames, {len(bags)} bags, {int(fh.flat.sum())} flat")
    t = NEAR_DISTANCE
    print(f"{'pairs':<34}{'n':>8}" + "".join(f"{f'q{q:g}':>7}" for q in qs)
          + f"{f'<= {t}':>9}")
    for k in (1, 2, 5, 10, 20, 40):
        same = tr[:-k] == tr[k:]
        d = phash.popcount(fh.code[:-k][same] ^ fh.code[k:][same])
        print(f"{f'same trajectory, {k} frames apart':<34}{d.size:>8}"
              + "".join(f"{int(np.quantile(d, q)):>7}" for q in qs)
              + f"{(d <= t).mean():>9.1%}")
    nearest = np.zeros(len(paths), np.uint8)
    for b in range(len(bags)):
        mine = bg == b
        nearest[mine], _ = phash.nearest(fh.code[mine], fh.code[~mine])
    print(f"{'nearest frame of another bag':<34}{nearest.size:>8}"
          + "".join(f"{int(np.quantile(nearest, q)):>7}" for q in qs)
          + f"{(nearest <= t).mean():>9.1%}")
    hist = np.bincount(nearest, minlength=65)
    print("another-bag nearest distance histogram (d: frames):",
          {d: int(c) for d, c in enumerate(hist) if c and d <= 20})


if __name__ == "__main__":
    main(sys.argv[1])
