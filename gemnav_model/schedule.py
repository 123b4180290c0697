"""The order in which training consumes samples: a pure function of sizes, weights and a seed.

A run with a fixed step budget reads a fixed-length prefix of one infinite sequence of
``(source, row)`` draws. Each draw picks a manifest with probability proportional to its weight
(the SCAND+TokenWalker ablation's 1:3 per-batch weighting is ``weights = (1, 3)``); within a
manifest, rows come in successive seeded permutations (epochs), so every row is seen once
before any is seen twice. Because the sequence depends only on the seed, "data position" is a
single integer: resuming at position p reproduces exactly what an uninterrupted run reads.
DDP rank r of W takes global positions r, r + W, r + 2W, ... (``shard``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from gemnav_model.errors import GemNavModelError


def _check(sizes: Sequence[int], weights: Sequence[float]) -> np.ndarray:
    if len(sizes) == 0 or len(sizes) != len(weights):
        raise GemNavModelError(
            f"need one weight per manifest, got {len(sizes)} manifests, {len(weights)} weights"
        )
    if any(int(s) <= 0 for s in sizes):
        raise GemNavModelError(
            f"every manifest needs at least one training row, sizes {list(sizes)}"
        )
    w = np.asarray(weights, dtype=np.float64)
    if not np.all(np.isfinite(w)) or np.any(w <= 0):
        raise GemNavModelError(f"mix weights must be positive, got {list(weights)}")
    return w / w.sum()


def sample_order(sizes: Sequence[int], weights: Sequence[float], n: int, seed: int) -> np.ndarray:
    """The first ``n`` draws, as an ``(n, 2)`` int64 array of ``(source, row)``."""
    p = _check(sizes, weights)
    rng = np.random.default_rng(seed)
    sources = rng.choice(len(sizes), size=n, p=p) if len(sizes) > 1 else np.zeros(n, dtype=np.int64)
    rows = np.empty(n, dtype=np.int64)
    for s, size in enumerate(sizes):
        picks = np.flatnonzero(sources == s)
        n_epochs = -(-len(picks) // int(size)) if len(picks) else 0
        # One generator per source, so adding a source does not reshuffle the others' rows.
        src_rng = np.random.default_rng([seed, s + 1])
        perm = np.concatenate(
            [src_rng.permutation(int(size)) for _ in range(n_epochs)] or [np.empty(0, np.int64)]
        )
        rows[picks] = perm[: len(picks)]
    return np.stack([sources.astype(np.int64), rows], axis=1)


def shard(order: np.ndarray, rank: int, world_size: int) -> np.ndarray:
    """Rank ``rank``'s share of a global order: positions ``rank, rank + W, ...``."""
    if world_size < 1 or not 0 <= rank < world_size:
        raise GemNavModelError(f"rank {rank} outside world size {world_size}")
    return order[rank::world_size]


def lr_factor(step: int, warmup_steps: int, total_steps: int = 0, kind: str = "constant") -> float:
    """Learning-rate multiplier for optimiser step ``step`` (0-based; step 0 is already > 0).

    Linear warm-up over the first ``warmup_steps`` steps, then ``constant`` (the paper's runs:
    it gives no decay), or ``linear`` / ``cosine`` decay from 1 at the end of warm-up to 0 at
    ``total_steps``.
    """
    if warmup_steps > 0 and step < warmup_steps:
        return (step + 1) / warmup_steps
    if kind == "constant" or total_steps <= warmup_steps:
        return 1.0
    frac = min(1.0, (step - warmup_steps) / (total_steps - warmup_steps))
    if kind == "linear":
        return 1.0 - frac
    if kind == "cosine":
        return 0.5 * (1.0 + math.cos(math.pi * frac))
    raise GemNavModelError(f"schedule {kind!r}: use constant, linear or cosine")
