"""Benchmark: ``extract --engine ray`` against ``--engine local --workers 2`` (extra ``ray``).

    python bench/bench_ray_extract.py [--bags 8] [--duration-s 20] [--workdir DIR] [--keep]

Writes ``--bags`` synthetic SCAND-like ROS1 bags (``gemnav-data synth``), then times, each in a
fresh process on the same warm page cache: ``extract --engine local --workers 2``,
``extract --engine ray`` (a local Ray started by the command, as a user without a cluster
gets it) and starting plus stopping a local Ray alone. The overhead per recording is
(ray - ray start - local) / bags. On a 2-core machine Ray cannot be faster; the point is that
the same command scales out to a cluster.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import time
from pathlib import Path

RAY_ALONE = "import ray; ray.init(include_dashboard=False, logging_level='ERROR'); ray.shutdown()"


def timed(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bags", type=int, default=8)
    ap.add_argument("--duration-s", type=float, default=20.0)
    ap.add_argument("--workdir", type=Path, default=Path("/tmp/gemnav-bench-ray"))
    ap.add_argument("--keep", action="store_true")
    args = ap.parse_args()
    work = args.workdir
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    bin_dir = Path(sys.executable).parent
    cli = [str(bin_dir / "gemnav-data")]
    subprocess.run([*cli, "synth", "--out", str(work / "bags"), "--profile", "scand-spot",
                    "--bags", str(args.bags), "--duration-s", str(args.duration_s),
                    "--seed", "1"], check=True, stdout=subprocess.DEVNULL)
    nbytes = sum(p.stat().st_size for p in (work / "bags").rglob("*") if p.is_file())
    base = [*cli, "extract", str(work / "bags"), "--corpus", "scand"]
    rows = [
        ("local --workers 2", timed([*base, "--out", str(work / "local"), "--workers", "2"])),
        ("ray (local Ray)", timed([*base, "--out", str(work / "ray"), "--engine", "ray"])),
        ("ray start + stop alone", timed([sys.executable, "-c", RAY_ALONE])),
    ]
    local, ray, start = (s for _, s in rows)
    print(f"{args.bags} bags, {nbytes / 1e6:.0f} MB ({work})")
    print(f"{'run':<24}{'seconds':>9}{'MB/s':>8}{'x local':>9}")
    for name, s in rows:
        print(f"{name:<24}{s:>9.2f}{nbytes / 1e6 / s:>8.1f}{s / local:>9.2f}")
    print(f"overhead per recording: {(ray - start - local) / args.bags:.2f} s "
          "((ray - ray start - local) / bags)")
    same = all((work / "local" / "scand" / f).read_bytes() == (work / "ray" / "scand" / f)
               .read_bytes() for f in ("index.parquet", "extract_report.json"))
    print(f"index and report byte-identical: {same}")
    if not args.keep:
        shutil.rmtree(work)
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
