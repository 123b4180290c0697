"""Benchmark: ``gemnav-data extract`` against the I/O floor and a decode/re-encode pipeline.

    python bench/bench_extract.py [--size-mb 320] [--workdir /tmp/gemnav-bench] [--keep]

Generates a SCAND-like ROS1 bag (1280x720 JPEGs on /image_raw/compressed at 15 Hz, nav_msgs/
Odometry on /odom at 50 Hz, header stamps a few ms before receive time) of at least
``--size-mb``, then runs, each in its own process (peak RSS from ``os.wait4``), on the same
warm page cache:

- extract: ``gemnav-data extract BAG --corpus scand --out ... --workers 1``;
- floor: rosbags' ROS1 reader, deserialise each CompressedImage, write its payload to its own
  file, nothing else (the I/O floor of any pipeline that stores JPEGs);
- decode: visualnav-transformer's ``process_bags.py`` manner: PIL decode, 4:3 centre crop,
  resize to 160x120, re-encode, write (every frame).

Prints a table with frames/s, MB/s (bag bytes over the stage's time), peak RSS and ratios.
Targets: extract >= 0.5x floor (aim 0.8x), >= 10x decode, peak RSS < 500 MB.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

T0_NS = 1_700_000_000_000_000_000
CAM_HZ, ODOM_HZ = 15.0, 50.0
TINY_FRAMES = 10  # a bag this small measures extract's fixed cost per run


def _frames(n_distinct: int = 6) -> list[bytes]:
    """Distinct 1280x720 JPEGs with texture (~220 KB each, like outdoor SCAND frames)."""
    import cv2

    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:720, 0:1280]
    out = []
    for k in range(n_distinct):
        base = (128 + 60 * np.sin(xx / (40 + 7 * k)) * np.cos(yy / (31 + 5 * k))).astype(np.float32)
        img = np.stack([base, np.roll(base, 50 * k, axis=1), base[::-1]], -1)
        img += rng.normal(0, 7, img.shape).astype(np.float32)
        out.append(
            cv2.imencode(
                ".jpg", np.clip(img, 0, 255).astype(np.uint8), [cv2.IMWRITE_JPEG_QUALITY, 85]
            )[1].tobytes()
        )
    return out


def generate(bag: Path, size_mb: float) -> dict[str, float]:
    from gemnav_data.synthetic.bagwrite import ImageSample, PoseSample, write_recording

    jpegs = _frames()
    n_img = int(np.ceil(size_mb * 1e6 / np.mean([len(j) for j in jpegs])))
    duration_s = n_img / CAM_HZ

    def poses():
        for i in range(int(duration_s * ODOM_HZ) + 10):
            t = i / ODOM_HZ
            a = t / 20.0  # 1 m/s on a 20 m circle
            stamp = T0_NS + round(t * 1e9)
            yield PoseSample(
                stamp + 4_000_000,
                stamp,
                (20 * np.cos(a), 20 * np.sin(a), 0.0),
                (0.0, 0.0, np.sin((a + np.pi / 2) / 2), np.cos((a + np.pi / 2) / 2)),
            )

    def images():
        for i in range(n_img):
            stamp = T0_NS + 50_000_000 + round(i / CAM_HZ * 1e9)
            yield ImageSample(stamp + 30_000_000, stamp, jpegs[i % len(jpegs)])

    t0 = time.perf_counter()
    write_recording(
        bag,
        "ros1",
        image_topic="/image_raw/compressed",
        pose_topic="/odom",
        poses=poses(),
        images=images(),
    )
    return {"frames": n_img, "seconds": time.perf_counter() - t0}


def _jpeg_payloads(bag: Path) -> Iterator[memoryview]:
    """Each CompressedImage payload of the bag, through rosbags' plain reader."""
    from rosbags.rosbag1 import Reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic == "/image_raw/compressed"]
        for c, _t, raw in reader.messages(connections=conns):
            yield store.deserialize_ros1(raw, c.msgtype).data  # type: ignore[attr-defined]


def stage_floor(bag: Path, out: Path) -> int:
    """The I/O floor: each JPEG payload written to its own file, nothing else."""
    out.mkdir(parents=True)
    n = 0
    for n, data in enumerate(_jpeg_payloads(bag), start=1):
        (out / f"{n:08d}.jpg").write_bytes(data)
    return n


def stage_decode(bag: Path, out: Path) -> int:
    """visualnav-transformer's process_bags.py: decode, 4:3 centre crop, 160x120, re-encode."""
    from PIL import Image

    out.mkdir(parents=True)
    n = 0
    for n, data in enumerate(_jpeg_payloads(bag), start=1):
        src = Image.open(io.BytesIO(bytes(data)))
        w, h = src.size
        cw = min(w, h * 4 // 3)
        ch = cw * 3 // 4
        left, top = (w - cw) // 2, (h - ch) // 2
        src.crop((left, top, left + cw, top + ch)).resize((160, 120)).save(out / f"{n}.jpg")
    return n


def stage_extract(bag: Path, out: Path) -> int:
    from gemnav_data.cli import main

    rc = main(["extract", str(bag), "--corpus", "scand", "--out", str(out), "--workers", "1"])
    if rc != 0:
        raise SystemExit(f"extract failed with {rc}")
    report = json.loads((out / "scand" / "extract_report.json").read_text())
    return sum(b.get("frames_kept", 0) for b in report["bags"])


def _vm_hwm_mb() -> float:
    """This process's own peak RSS (VmHWM is per address space, reset by exec)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return float("nan")


STAGES = {"extract": stage_extract, "floor": stage_floor, "decode": stage_decode}


def run_stage(name: str, bag: Path, out: Path) -> dict[str, float]:
    """Run one stage in a child process: its own timing and peak RSS."""
    proc = subprocess.Popen(
        [sys.executable, __file__, "--stage", name, str(bag), str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
    )
    assert proc.stdout is not None
    lines = proc.stdout.read().decode().strip().splitlines()
    _, status, usage = os.wait4(proc.pid, 0)
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"stage {name} failed: {lines[-5:]}")
    res: dict[str, float] = json.loads(lines[-1])
    # ru_maxrss of a child also counts the parent's RSS at fork time (Linux keeps the
    # pre-exec high-water mark), so the child's own VmHWM is the number reported.
    res["rss_mb"] = res["hwm_mb"] if res["hwm_mb"] == res["hwm_mb"] else usage.ru_maxrss / 1024
    shutil.rmtree(out, ignore_errors=True)
    return res


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--stage":
        name, bag, out = sys.argv[2], Path(sys.argv[3]), Path(sys.argv[4])
        t0 = time.perf_counter()
        n = STAGES[name](bag, out)
        dt = time.perf_counter() - t0
        print(json.dumps({"frames": n, "seconds": dt, "hwm_mb": _vm_hwm_mb()}))
        return
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size-mb", type=float, default=320.0)
    ap.add_argument("--workdir", type=Path, default=Path("/tmp/gemnav-bench"))
    ap.add_argument("--keep", action="store_true", help="keep the bag and outputs")
    ap.add_argument("--rounds", type=int, default=3, help="runs of floor and extract (best kept)")
    args = ap.parse_args()
    work = args.workdir
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    bag, tiny = work / "A_Spot_Bench_Mon_Jan_1_0.bag", work / "tiny.bag"
    gen = generate(bag, args.size_mb)
    generate(tiny, TINY_FRAMES * 0.17)
    size_mb = bag.stat().st_size / 1e6
    print(f"generated {bag} ({size_mb:.0f} MB, {gen['frames']} frames) in {gen['seconds']:.1f} s")
    with bag.open("rb") as f:  # warm the page cache once, equally for every stage
        while f.read(1 << 24):
            pass
    runs: dict[str, list[dict[str, float]]] = {"floor": [], "extract": [], "decode": []}
    # Floor and extract alternate for a few rounds (the machine is shared: best of N); the
    # slow decode path runs once. Outputs are deleted and synced between runs so no stage
    # pays for another's dirty-page writeback.
    for name in ["floor", "extract"] * args.rounds + ["decode"]:
        os.sync()
        runs[name].append(run_stage(name, bag, work / f"out-{name}"))
    fixed_s = min(run_stage("extract", tiny, work / "out-tiny")["seconds"] for _ in range(2))
    best = {k: min(v, key=lambda r: r["seconds"]) for k, v in runs.items()}
    for k in ("floor", "extract"):
        print(f"{k} runs (s): " + ", ".join(f"{r['seconds']:.2f}" for r in runs[k]))
    fps = {k: r["frames"] / r["seconds"] for k, r in best.items()}
    print(
        f"\n{'stage':<8} {'frames':>7} {'s':>7} {'frames/s':>9} {'MB/s':>7} {'peak RSS MB':>12} "
        f"{'extract / stage':>16}"
    )
    for name, r in best.items():
        print(
            f"{name:<8} {r['frames']:>7.0f} {r['seconds']:>7.2f} {fps[name]:>9.0f} "
            f"{size_mb / r['seconds']:>7.0f} {r['rss_mb']:>12.0f} "
            f"{fps['extract'] / fps[name]:>15.2f}x"
        )
    ext = best["extract"]
    marginal = ext["frames"] / (ext["seconds"] - fixed_s)
    print(
        f"\nextract throughput = {fps['extract'] / fps['floor']:.2f}x floor "
        "(target >= 0.5, aim 0.8), "
        f"{fps['extract'] / fps['decode']:.1f}x decode path (target >= 10), "
        f"peak RSS {ext['rss_mb']:.0f} MB (target < 500)"
    )
    print(
        f"extract's fixed cost per run (imports, open, index, report; a {TINY_FRAMES}-frame bag): "
        f"{fixed_s:.2f} s; beyond it {marginal:.0f} frames/s = "
        f"{marginal / fps['floor']:.2f}x the floor"
    )
    if not args.keep:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
