"""Render speed of the synthetic world, and synth throughput, on one core.

    python bench/bench_world.py [--seconds 2]

Prints frames/s of ``World.render`` (and render + JPEG q90 encode) at the sizes the toolkit
uses: 96x54 (the embedded default), 128x72, 640x360 and 1280x720 (benchmarks), then the wall
time of ``synth_corpus`` for one default-sized Spot recording.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import cv2
import numpy as np

from gemnav_data.synthetic.synth import synth_corpus
from gemnav_data.synthetic.world import World

SIZES = ((96, 54), (128, 72), (640, 360), (1280, 720))


def _rate(fn, poses: np.ndarray, seconds: float) -> float:
    fn(*poses[0])  # warm-up
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        fn(*poses[n % len(poses)])
        n += 1
    return n / (time.perf_counter() - t0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=2.0, help="time per measurement")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    world = World(0)
    rng = np.random.default_rng(0)
    poses = np.stack([rng.uniform(-20, 20, 64), rng.uniform(-20, 20, 64),
                      rng.uniform(-np.pi, np.pi, 64)], axis=-1)
    print(f"{'size':>10}  {'render fps':>10}  {'render+jpeg fps':>15}  {'ms/frame':>8}")
    for w, h in SIZES:
        def render(x: float, y: float, yaw: float, w: int = w, h: int = h) -> np.ndarray:
            return world.render(x, y, yaw, w, h)

        def encode(x: float, y: float, yaw: float, w: int = w, h: int = h) -> bytes:
            _, buf = cv2.imencode(".jpg", world.render(x, y, yaw, w, h),
                                   [cv2.IMWRITE_JPEG_QUALITY, 90])
            return buf.tobytes()

        r = _rate(render, poses, args.seconds)
        e = _rate(encode, poses, args.seconds)
        print(f"{w:>5}x{h:<4}  {r:>10.1f}  {e:>15.1f}  {1000 / r:>8.2f}")
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        (path,) = synth_corpus(tmp, "scand-spot", n_bags=1)
        dt = time.perf_counter() - t0
        size = os.path.getsize(path) / 1e6
        print(f"synth scand-spot, 1 bag, defaults (75 s, 96x54, 25 Hz): {dt:.1f} s, {size:.1f} MB")


if __name__ == "__main__":
    main()
