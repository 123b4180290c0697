"""Benchmark: ``gemnav-data export --format vnt`` against copying the store's files.

    python bench/bench_export.py [--frames 4000] [--workdir /tmp/gemnav-bench-export] [--keep]

Writes a frame store of ``--frames`` real-size JPEGs (1280x720, ~145 KB each: a 4000-frame
store is ~580 MB, like 200 s of SCAND at 20 Hz) in 20 trajectories, then times, on the same
warm page cache, each once in a fresh process:

- copy: ``cp -r`` of the store folder (every file's bytes copied: the floor of any export
  that copies);
- export: ``gemnav-data export --format vnt`` (hard links where the output shares the store's
  filesystem, the default);
- export-copy: the same with hard links refused (``os.link`` made to fail with EXDEV, as across
  filesystems), so every frame is copied;
- export, no startup: ``export_vnt`` timed inside a process that has already imported the
  toolkit (the command minus interpreter start and the pandas/pyarrow imports, a fixed cost);
- python start + imports: that fixed cost alone.

Prints a table: seconds, frames/s, MB/s, and the ratio to copy. Target: export < 2x copy
(checked on the whole command).
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

N_TRAJ = 20


def _jpegs(n_distinct: int = 8) -> list[bytes]:
    import cv2

    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:720, 0:1280]
    out = []
    for k in range(n_distinct):
        base = (128 + 60 * np.sin(xx / (40 + 7 * k)) * np.cos(yy / (31 + 5 * k))).astype(np.float32)
        img = np.stack([base, np.roll(base, 50 * k, axis=1), base[::-1]], -1)
        img += rng.normal(0, 6, img.shape).astype(np.float32)
        out.append(cv2.imencode(".jpg", np.clip(img, 0, 255).astype(np.uint8),
                                [cv2.IMWRITE_JPEG_QUALITY, 82])[1].tobytes())
    return out


def make_store(root: Path, n_frames: int) -> int:
    """A corpus folder with poses and real-size JPEGs; returns the bytes of its images."""
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
    from manifest_fixtures import walk, write_store

    rng = np.random.default_rng(0)
    per = n_frames // N_TRAJ
    trajs = [(f"bag{i:02d}_000", f"bag{i:02d}", *walk(rng, per)) for i in range(N_TRAJ)]
    write_store(root, trajs, images=False)
    jpegs = _jpegs()
    total = 0
    for traj_id, *_ in trajs:
        (root / traj_id / "frames").mkdir()
        for f in range(per):
            data = jpegs[f % len(jpegs)]
            (root / traj_id / "frames" / f"{f:06d}.jpg").write_bytes(data)
            total += len(data)
    return total


_NO_LINKS = (
    "import errno, os, sys\n"
    "def refuse(*a, **k):\n"
    "    raise OSError(errno.EXDEV, 'cross-device link')\n"
    "os.link = refuse\n"
    "from gemnav_data.cli import main\n"
    "sys.exit(main(sys.argv[1:]))\n"
)


_IN_PROCESS = (
    "import sys, time\n"
    "from pathlib import Path\n"
    "from gemnav_data.export import export_vnt, split_of_trajs\n"
    "from gemnav_data.framestore import open_store\n"
    "t0 = time.perf_counter()\n"
    "store = open_store(sys.argv[1])\n"
    "export_vnt(store, Path(sys.argv[2]), split_of_trajs(store, None, None), None)\n"
    "print(time.perf_counter() - t0)\n"
)


def in_process(store: Path, out: Path) -> float:
    """export_vnt's own time, after the interpreter started and imported the toolkit."""
    res = subprocess.run([sys.executable, "-c", _IN_PROCESS, str(store), str(out)], check=True,
                         capture_output=True, text=True)
    return float(res.stdout.strip())


def timed(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=4000)
    ap.add_argument("--workdir", type=Path, default=Path("/tmp/gemnav-bench-export"))
    ap.add_argument("--keep", action="store_true", help="keep the work folder")
    args = ap.parse_args()
    work = args.workdir
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    store = work / "frames" / "scand"
    nbytes = make_store(store, args.frames)
    n = (args.frames // N_TRAJ) * N_TRAJ
    subprocess.run(["cat", *map(str, store.glob("*/frames/*.jpg"))], check=True,
                   stdout=subprocess.DEVNULL)  # warm the page cache for every row alike
    py = sys.executable
    export = [py, "-m", "gemnav_data.cli", "export", "--frames", str(store), "--format", "vnt"]
    rows = [
        ("copy (cp -r)", timed(["cp", "-r", str(store), str(work / "copy")])),
        ("export vnt (hard links)", timed([*export, "--out", str(work / "vnt")])),
        ("export vnt (copies)", timed([py, "-c", _NO_LINKS, *export[3:],
                                       "--out", str(work / "vnt-copy")])),
        ("export vnt, no startup", in_process(store, work / "vnt-in")),
        ("python start + imports", timed([py, "-c", "import gemnav_data.export"])),
    ]
    base = rows[0][1]
    print(f"store: {n} frames, {nbytes / 1e6:.0f} MB of JPEG in {N_TRAJ} trajectories "
          f"({work})")
    print(f"{'stage':<26}{'seconds':>9}{'frames/s':>10}{'MB/s':>8}{'x copy':>8}")
    for name, s in rows:
        print(f"{name:<26}{s:>9.2f}{n / s:>10.0f}{nbytes / 1e6 / s:>8.0f}{s / base:>8.2f}")
    ok = rows[1][1] < 2 * base
    print(f"target export < 2x copy: {'met' if ok else 'NOT met'} ({rows[1][1] / base:.2f}x)")
    if not args.keep:
        shutil.rmtree(work)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
