"""Benchmark: `gemnav-data build` on a SCAND-scale frame store (poses only).

    python bench/bench_build.py [--trajectories 124] [--frames 320000] [--keep DIR]

Writes a synthetic store (124 walking trajectories with stops, >= 300k frames at 20 Hz, in a
temporary folder), then measures, each in a fresh subprocess: reading every pose table (the
same reader the build uses), the full build (distance sampler, h = 0, mix 1,1,1, flip,
negatives, stride = sigma, far_goal drop: the recipes' defaults), the same build with stride 1
(every frame a candidate: the heaviest setting) and validate. Peak RSS is each child's own
ru_maxrss (os.wait4).
Targets: build <= 20 s, < 2 GB, <= 5x the pose-read time.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from manifest_fixtures import walk, write_store

READ_ONLY = (
    "import sys, time; t0 = time.perf_counter();"
    "from gemnav_data.build import load_poses; from gemnav_data.framestore import open_store;"
    "t1 = time.perf_counter(); p = load_poses(open_store(sys.argv[1]));"
    "print(p.x_m.size, t1 - t0, time.perf_counter() - t1)"
)


def in_process_stages(store: Path, out: Path) -> dict[str, float]:
    """Seconds per build stage, in this process (imports already done)."""
    from gemnav_data import build, selection, splitlist
    from gemnav_data.framestore import open_store
    from gemnav_data.manifest import write_manifest
    marks = [("open store + config", time.perf_counter())]
    st = open_store(store)
    cfg = build.resolve_config(build.BuildConfig(), st)
    marks.append(("read poses", time.perf_counter()))
    poses = build.load_poses(st)
    marks.append(("splits", time.perf_counter()))
    traj_split, _, _ = splitlist.assign_splits(poses, st, cfg.val_groups, cfg.split_seed,
                                               cfg.val_frac, bool(cfg.val_only))
    marks.append(("sample + filter + stop share", time.perf_counter()))
    rows, counts = selection.sample_rows(poses, cfg, traj_split)
    marks.append(("mix, negatives, flips, eval", time.perf_counter()))
    rows = build.augment_rows(poses, rows, cfg, counts, traj_split)
    marks.append(("arrow table", time.perf_counter()))
    table = build.to_table(poses, rows, cfg)
    marks.append(("write parquet", time.perf_counter()))
    write_manifest(table, {"counts": counts}, out, overwrite=True)
    marks.append(("", time.perf_counter()))
    return {name: marks[i + 1][1] - t for i, (name, t) in enumerate(marks[:-1])}


def make_store(root: Path, n_traj: int, n_frames: int, seed: int = 0) -> Path:
    rng = np.random.default_rng(seed)
    lengths = rng.integers(600, 4400, size=n_traj)
    lengths = np.maximum(lengths * n_frames // lengths.sum() + 1, 40)
    # Like SCAND: most bags give one segment, some are cut into two or three.
    group = np.minimum(np.cumsum(rng.random(n_traj) < 0.8), n_traj)
    trajs = []
    for i, n in enumerate(lengths):
        x, y, yaw = walk(rng, int(n))
        trajs.append((f"bag{group[i]:03d}_seg{i:03d}", f"bag{group[i]:03d}", x, y, yaw))
    return write_store(root, trajs, images=False)


def child(cmd: list[str]) -> tuple[float, float, str]:
    """Wall time (s), peak RSS of this one child (MiB, from wait4's rusage) and its stdout."""
    with tempfile.TemporaryFile("w+") as out:
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=out)
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t0
        proc.returncode = os.waitstatus_to_exitcode(status)
        if proc.returncode:
            raise SystemExit(f"{cmd} failed with exit status {proc.returncode}")
        out.seek(0)
        return wall, usage.ru_maxrss / 1024.0, out.read()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trajectories", type=int, default=124)
    ap.add_argument("--frames", type=int, default=320_000)
    ap.add_argument("--keep", help="write the store and manifest here instead of a temp dir")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(args.keep or tmp)
        store = work / "frames" / "scand"
        t0 = time.perf_counter()
        if not (store / "index.parquet").exists():
            make_store(store, args.trajectories, args.frames)
        made = time.perf_counter() - t0
        out = work / "scand_d_h0_m111.parquet"
        read_wall, read_rss, read_out = child([sys.executable, "-c", READ_ONLY, str(store)])
        n_frames, read_imports, read_inproc = read_out.split()
        cli = [sys.executable, "-m", "gemnav_data.cli"]
        build_wall, build_rss, build_out = child(
            [*cli, "build", "--frames", str(store), "--out", str(out), "--overwrite"])
        s1_wall, s1_rss, s1_out = child(
            [*cli, "build", "--frames", str(store), "--out", str(work / "stride1.parquet"),
             "--overwrite", "--stride", "1"])
        val_wall, val_rss, _ = child([*cli, "validate", str(out), "--frames", str(store),
                                         "--poses-only"])
        rows = int(build_out.split(": ")[1].split()[0])
        print(f"store: {args.trajectories} trajectories, {int(n_frames)} frames "
              f"(written in {made:.1f} s); manifest {rows} rows, "
              f"{out.stat().st_size / 2**20:.1f} MiB")
        print(f"{'stage':34s} {'wall s':>8s} {'peak RSS MiB':>13s}")
        print(f"{'read all pose tables (subprocess)':34s} {read_wall:8.2f} {read_rss:13.0f}")
        print(f"{'  of which imports':34s} {float(read_imports):8.2f}")
        print(f"{'  of which open + read':34s} {float(read_inproc):8.2f}")
        print(f"{'build (subprocess, CLI)':34s} {build_wall:8.2f} {build_rss:13.0f}")
        s1_rows = int(s1_out.split(": ")[1].split()[0])
        print(f"{'build --stride 1 (subprocess)':34s} {s1_wall:8.2f} {s1_rss:13.0f}"
              f"   ({s1_rows} rows)")
        print(f"{'validate (subprocess, CLI)':34s} {val_wall:8.2f} {val_rss:13.0f}")
        stages = in_process_stages(store, work / "inproc.parquet")
        for name, sec in stages.items():
            print(f"{'  in-process: ' + name:34s} {sec:8.2f}")
        total = sum(stages.values())
        print(f"build rows/s: {rows / build_wall:,.0f} (CLI), {rows / total:,.0f} (in-process); "
              f"build / read: {build_wall / read_wall:.1f}x (subprocesses), "
              f"{total / stages['read poses']:.1f}x (in-process); targets <= 5x, <= 20 s, "
              "< 2048 MiB")


if __name__ == "__main__":
    main()
