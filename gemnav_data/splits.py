"""Trajectory-disjoint train/val splits and the fixed evaluation subset.

Splits are made on ``source_group`` (the bag a segment came from), so segments of one bag never
straddle splits. Groups are ordered by ``sha256(f"{seed}:{group}")``, a function of the seed and
the group NAME only: adding, removing or reordering files moves no other group. The first
``n_val`` groups in that order are validation, where ``n_val = round(val_frac * n_groups)``,
raised to 1 when there are >= 2 groups and val_frac > 0, and capped at ``n_groups - 1`` unless
val_frac = 1 (so a train split remains). A validation-only corpus puts every group in val.

Eval subset rule (paper, "Validation Setup Detail"): in the val split, ``size`` rows (500), or
every row when the split has fewer. The size is shared equally among the modalities present
(water-filling: a modality with fewer rows than its share gives the rest to the others; a unit
left over goes to the lowest modality id with room). Within a modality the quota is shared
among targets in proportion to their counts (largest remainder, ties to target order), so stop
(``goal_reached``) and negative rows appear at their share. Rows of each (modality, target) cell
are drawn uniformly with the build's generator.
"""

from __future__ import annotations

import hashlib

import numpy as np
from numpy.typing import NDArray

SPLITS = ("train", "val")
TRAIN, VAL = 0, 1


def group_order(groups: list[str], seed: int) -> list[str]:
    """Distinct groups in the seeded, name-determined order."""
    def key(g: str) -> str:
        return hashlib.sha256(f"{seed}:{g}".encode()).hexdigest()
    return sorted(set(groups), key=lambda g: (key(g), g))


def n_val_groups(n_groups: int, val_frac: float) -> int:
    if n_groups == 0 or val_frac <= 0:
        return 0
    if val_frac >= 1:
        return n_groups
    n = max(1, round(val_frac * n_groups)) if n_groups >= 2 else 0
    return min(n, n_groups - 1)


def assign_groups(groups: list[str], seed: int, val_frac: float,
                  val_only: bool) -> dict[str, int]:
    """Split code (TRAIN or VAL) of every group."""
    order = group_order(groups, seed)
    n_val = len(order) if val_only else n_val_groups(len(order), val_frac)
    return {g: (VAL if i < n_val else TRAIN) for i, g in enumerate(order)}


def _largest_remainder(total: int, weights: NDArray[np.int64]) -> NDArray[np.int64]:
    """Integer shares of ``total`` proportional to ``weights`` (sum of weights >= total)."""
    w = weights.astype(np.float64)
    exact = total * w / w.sum()
    base = np.floor(exact).astype(np.int64)
    left = total - int(base.sum())
    order = np.lexsort((np.arange(len(w)), -(exact - base)))
    base[order[:left]] += 1
    return base


def modality_quotas(counts: dict[int, int], size: int) -> dict[int, int]:
    """Water-filled equal shares of ``size`` among modalities with rows (see module docstring)."""
    present = sorted(m for m, c in counts.items() if c > 0)
    quota = dict.fromkeys(present, 0)
    left = min(size, sum(counts[m] for m in present))
    for i, m in enumerate(sorted(present, key=lambda m: (counts[m], m))):
        share = min(counts[m], left // (len(present) - i))
        quota[m] = share
        left -= share
    for m in present:
        if left and counts[m] > quota[m]:
            extra = min(left, counts[m] - quota[m])
            quota[m] += extra
            left -= extra
    return quota


def eval_cell_quotas(modality: NDArray[np.integer], target: NDArray[np.integer],
                     size: int) -> dict[tuple[int, int], int]:
    """Rows per (modality, target code) in an eval subset drawn from these rows."""
    counts = {int(m): int((modality == m).sum()) for m in np.unique(modality)}
    out: dict[tuple[int, int], int] = {}
    for m, q in modality_quotas(counts, size).items():
        targets = np.unique(target[modality == m])
        cell_n = np.array([((modality == m) & (target == k)).sum() for k in targets], np.int64)
        for k, n in zip(targets, _largest_remainder(q, cell_n), strict=True):
            out[(m, int(k))] = int(n)
    return out


def eval_subset(modality: NDArray[np.integer], target: NDArray[np.integer],
                is_val: NDArray[np.bool_], size: int,
                rng: np.random.Generator) -> NDArray[np.bool_]:
    """Mask of the eval-subset rows (only val rows; see the module docstring)."""
    chosen = np.zeros(modality.size, dtype=bool)
    val = np.flatnonzero(is_val)
    if not val.size:
        return chosen
    quotas = eval_cell_quotas(modality[val], target[val], size)
    for (m, k), q in sorted(quotas.items()):
        cell = val[(modality[val] == m) & (target[val] == k)]
        chosen[cell[rng.permutation(cell.size)[:q]]] = True
    return chosen
