"""Image-loading throughput: plain full decode vs load_view's reduced decode vs a DataLoader.

Run:  python bench/bench_loader.py            (defaults: 300 frames 1280x720, q90, size 224)
      python bench/bench_loader.py --frames 100 --repeats 2 --loader-crop center

Measures, in one run on generated JPEG frames in a temp dir:
  (a) plain: read + full cv2.imdecode + crop + INTER_AREA resize + BGR->RGB, one process;
  (b) load_view (reduced-scale decoding where the crop box allows), one process;
  (c) a torch DataLoader (worker processes) over a Dataset whose sample is a history-2 ego
      sample: 2 history + 1 current + 1 goal view via load_view.
(a) and (b) run with cv2 limited to one thread, so their rate is per core; (c) reports the total
and the total divided by the cores its workers can use. Best of --repeats passes (the box is
shared), after one untimed pass that warms the page cache.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from gemnav_model.images import CROP_MODES, CropMode, _reduction, crop_box, load_view

MODES: tuple[CropMode, ...] = ("stretch", "top", "center")  # CROP_MODES, typed
HISTORY = 2
HISTORY_DELTA = 3  # frames between history views
GOAL_AHEAD = 20  # frames from current to goal


def render_frames(out_dir: Path, n: int, width: int, height: int, quality: int, seed: int) -> int:
    """Write n photo-like frames (gradients, blurred texture, fine noise, shapes); total bytes."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    sky = np.stack([200 - 80 * yy / height, 170 - 40 * yy / height, 120 + 60 * xx / width], -1)
    coarse = cv2.resize(
        rng.normal(0, 25, (height // 16, width // 16, 3)).astype(np.float32),
        (width, height),
        interpolation=cv2.INTER_CUBIC,
    )
    total = 0
    for i in range(n):
        shift = 7 * i  # the camera "moves": texture slides, shapes change
        frame = sky + np.roll(coarse, shift, axis=1) + rng.normal(0, 4, sky.shape)
        img = frame.clip(0, 255).astype(np.uint8)
        for _ in range(12):
            color = tuple(int(c) for c in rng.integers(0, 256, 3))
            x, y = int(rng.integers(0, width)), int(rng.integers(height // 3, height))
            if rng.random() < 0.5:
                cv2.circle(img, (x, y), int(rng.integers(10, 120)), color, -1, cv2.LINE_AA)
            else:
                w, h = (int(v) for v in rng.integers(20, 250, 2))
                cv2.rectangle(img, (x, y), (x + w, y + h), color, -1)
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])
        assert ok
        (out_dir / f"{i:06d}.jpg").write_bytes(buf.tobytes())
        total += buf.size
    return total


def plain_view(path: Path, crop: CropMode, size: int) -> np.ndarray:
    """The straightforward path: full decode, crop, resize, RGB."""
    img = cv2.imdecode(np.frombuffer(path.read_bytes(), np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError(f"{path}: cv2 could not decode it")
    x0, y0, x1, y1 = crop_box(img.shape[1], img.shape[0], crop)
    out = cv2.resize(img[y0:y1, x0:x1], (size, size), interpolation=cv2.INTER_AREA)
    return cv2.cvtColor(out, cv2.COLOR_BGR2RGB)


def images_per_s(
    fns: list[Callable[[Path], np.ndarray]], paths: list[Path], repeats: int
) -> list[float]:
    """Best-of-repeats images/s of each fn; passes interleave so load swings hit all alike."""
    for fn in fns:  # warm the page cache and the code paths
        for p in paths:
            fn(p)
    best_s = [float("inf")] * len(fns)
    for _ in range(repeats):
        for k, fn in enumerate(fns):
            t0 = time.perf_counter()
            for p in paths:
                fn(p)
            best_s[k] = min(best_s[k], time.perf_counter() - t0)
    return [len(paths) / s for s in best_s]


class EgoHistoryDataset(Dataset[torch.Tensor]):
    """Minimal history-2 ego sample: views [t-2d, t-d, t, goal] as a (4, S, S, 3) uint8 tensor."""

    def __init__(self, paths: list[Path], n_samples: int, crop: CropMode, size: int) -> None:
        self.paths, self.crop, self.size = paths, crop, size
        lo, hi = HISTORY * HISTORY_DELTA, len(paths) - GOAL_AHEAD
        self.t = lo + np.arange(n_samples) % (hi - lo)

    def __len__(self) -> int:
        return len(self.t)

    def __getitem__(self, i: int) -> torch.Tensor:
        t = int(self.t[i])
        frames = [t - k * HISTORY_DELTA for k in range(HISTORY, 0, -1)] + [t, t + GOAL_AHEAD]
        views = [load_view(self.paths[f], crop=self.crop, size=self.size) for f in frames]
        return torch.from_numpy(np.stack(views))


def _one_thread_worker(_: int) -> None:
    cv2.setNumThreads(1)
    torch.set_num_threads(1)


def loader_samples_per_s(ds: EgoHistoryDataset, workers: int, batch: int, repeats: int) -> float:
    """Samples/s over whole epochs, timed from the first batch (worker start-up excluded)."""
    best = 0.0
    for _ in range(repeats):
        loader = DataLoader(
            ds, batch_size=batch, num_workers=workers, worker_init_fn=_one_thread_worker
        )
        it = iter(loader)
        next(it)
        t0 = time.perf_counter()
        n = sum(len(b) for b in it)
        best = max(best, n / (time.perf_counter() - t0))
    return best


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--frames", type=int, default=300, help="generated JPEG files")
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=720)
    ap.add_argument("--quality", type=int, default=90)
    ap.add_argument("--size", type=int, default=224, help="output side (pixels)")
    ap.add_argument("--repeats", type=int, default=5, help="timed passes; the best is reported")
    ap.add_argument("--workers", type=int, default=2, help="DataLoader num_workers")
    ap.add_argument("--batch", type=int, default=8, help="DataLoader batch size")
    ap.add_argument("--loader-samples", type=int, default=400)
    ap.add_argument("--loader-crop", choices=CROP_MODES, default="stretch")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    if args.frames < HISTORY * HISTORY_DELTA + GOAL_AHEAD + 1:
        ap.error(f"--frames must be > {HISTORY * HISTORY_DELTA + GOAL_AHEAD}")

    cores = os.cpu_count() or 1
    with tempfile.TemporaryDirectory(prefix="gemnav-bench-") as tmp:
        root = Path(tmp)
        nbytes = render_frames(root, args.frames, args.width, args.height, args.quality, args.seed)
        paths = sorted(root.glob("*.jpg"))
        print(
            f"{len(paths)} frames {args.width}x{args.height} q{args.quality}, "
            f"mean {nbytes / len(paths) / 1024:.0f} KiB; output {args.size}x{args.size}; "
            f"{cores} cores; cv2 {cv2.__version__}, torch {torch.__version__}, "
            f"python {sys.version.split()[0]}; load avg {os.getloadavg()[0]:.2f} at start"
        )
        print()
        print(
            f"{'crop':8} {'decode':>6} {'(a) plain img/s/core':>21} "
            f"{'(b) load_view img/s/core':>25} {'(b)/(a)':>8}"
        )
        cv2.setNumThreads(1)  # (a) and (b): one core
        for crop in MODES:
            factor = _reduction(crop_box(args.width, args.height, crop), args.size)[0]
            rate_a, rate_b = images_per_s(
                [
                    partial(plain_view, crop=crop, size=args.size),
                    partial(load_view, crop=crop, size=args.size),
                ],
                paths,
                args.repeats,
            )
            print(
                f"{crop:8} {'1/' + str(factor):>6} {rate_a:21.1f} {rate_b:25.1f} "
                f"{rate_b / rate_a:7.2f}x"
            )
        cv2.setNumThreads(0)

        ds = EgoHistoryDataset(paths, args.loader_samples, args.loader_crop, args.size)
        views = HISTORY + 2
        rate_c = loader_samples_per_s(ds, args.workers, args.batch, args.repeats)
        used = min(args.workers, cores) if args.workers > 0 else 1
        print()
        print(
            f"(c) DataLoader, num_workers={args.workers}, batch {args.batch}, crop "
            f"{args.loader_crop}, sample = {HISTORY} history + 1 current + 1 goal views:"
        )
        print(
            f"    {rate_c:.1f} samples/s total ({rate_c * views:.1f} img/s), "
            f"{rate_c / used:.1f} samples/s per core ({rate_c * views / used:.1f} img/s/core, "
            f"{used} cores)"
        )
        print(f"load avg {os.getloadavg()[0]:.2f} at end (the box is shared: >2 means contention)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
