"""Train/val splits that belong to the bags, and the fixed evaluation subset.

Splits are made on ``source_group`` (the bag a segment came from), so segments of one bag never
straddle splits. Two rules, both functions of the group NAME and a split seed only (never of the
sampling seed, the mix, h, the sampler or the other bags):

- hash rule (the default): a group is in val iff ``u(g) < val_frac``, where ``u(g)`` is
  ``sha256(f"{split_seed}:{g}")`` read as a number in [0, 1). Each group decides alone, so
  adding or removing a bag never moves another, and two stores holding overlapping bags agree
  on every common bag. It can leave val empty or a robot out of val; ``build`` then warns and
  names the fix below (it never moves bags to repair it).
- a val list (``gemnav-data split`` writes one, ``build --val-groups FILE`` reads it): exactly
  the listed groups are val. ``stratified_val`` makes it per robot: each robot's groups in
  ``u`` order, the first ``round(val_frac * n)`` of them val, at least one and at most n - 1
  when the robot has two or more (a robot with one bag follows the hash rule).

Split groups (``split_by``): ``bag`` makes each source group (bag) its own split group;
``route`` derives the split group from the bag name with the corpus profile's ``split_group``
regex (``re.fullmatch``). The regex names either a ``route`` group (its text is the route) or a
``from`` and a ``to`` group (direction-insensitive: the two place names, case-folded, sorted and
joined by ``_``, so ``AHG_Library`` and ``Library_AHG`` are one route). A matched bag's split
group is ``route:<route>``; a bag whose name does not match is its own split group (the
metadata counts and names these bags). Every rule below works on split groups, so all bags of
one route land in one split.

A validation-only corpus puts every group in val. The split's fingerprint is
``sha256`` of the sorted val group names joined by newlines (first 16 hex digits).

Eval subset rule (paper, "Validation Setup Detail"): in the val split, ``size`` rows (500), or
every row when the split has fewer, at most one row per (traj_id, t) (a flip twin and its
original are one sample: which of the two is drawn). Samples are shared equally among the
modalities present, each modality's share equally among the robots present (water-filling: a
cell with fewer samples than its share gives the rest to the others; a unit left over goes to
the lowest key with room); within a (modality, robot) cell the quota is shared among targets in
proportion to their counts (largest remainder, ties to target order), so stop and negative rows
appear at their share. Samples of each cell are drawn uniformly with the build's generator.
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import TypeVar

import numpy as np
from numpy.typing import NDArray

from gemnav_data.errors import GemNavDataError

SPLITS = ("train", "val")
TRAIN, VAL = 0, 1
SPLIT_BY = ("bag", "route")
ROUTE_PREFIX = "route:"
K = TypeVar("K", int, tuple[int, int])


def pattern_problem(pattern: str) -> str:
    """Why ``pattern`` cannot be a ``split_group`` regex ("" when it can)."""
    try:
        names = set(re.compile(pattern).groupindex)
    except re.error as exc:
        return f"split_group {pattern!r} is not a valid regex ({exc})"
    if "route" not in names and not {"from", "to"} <= names:
        return (f"split_group {pattern!r} has no named group (?P<route>...) nor the pair "
                "(?P<from>...) and (?P<to>...); add one")
    return ""


def split_groups(bags: Iterable[str], split_by: str,
                 pattern: str) -> tuple[dict[str, str], list[str]]:
    """The split group of every bag, and the bags that fell back to their own group."""
    names = sorted(set(bags))
    if split_by == "bag":
        return {b: b for b in names}, []
    rx = re.compile(pattern)
    out: dict[str, str] = {}
    unmatched: list[str] = []
    for b in names:
        m = rx.fullmatch(b)
        if m is None:
            out[b] = b
            unmatched.append(b)
        elif "route" in rx.groupindex:
            out[b] = ROUTE_PREFIX + m["route"].casefold()
        else:
            out[b] = ROUTE_PREFIX + "_".join(sorted((m["from"].casefold(), m["to"].casefold())))
    clash = sorted(set(unmatched) & {out[b] for b in names if out[b] != b})
    if clash:
        raise GemNavDataError(f"bag name(s) {clash[:3]} equal a route group name; rename them")
    return out, unmatched


def group_robots(group_of_bag: Mapping[str, str],
                 robot_of_bag: Mapping[str, str]) -> dict[str, str]:
    """Robot of each split group: the robot of most of its bags (ties: the first by name)."""
    votes: dict[str, dict[str, int]] = {}
    for b, g in group_of_bag.items():
        r = robot_of_bag.get(b, "")
        votes.setdefault(g, {})[r] = votes.setdefault(g, {}).get(r, 0) + 1
    return {g: min(v, key=lambda r: (-v[r], r)) for g, v in votes.items()}


def group_u(group: str, split_seed: int) -> float:
    """The group's hash position in [0, 1) for this split seed."""
    digest = hashlib.sha256(f"{split_seed}:{group}".encode()).digest()
    return int.from_bytes(digest[:8], "big") / 2.0**64


def assign_groups(groups: Iterable[str], split_seed: int, val_frac: float, val_only: bool,
                  val_list: Iterable[str] | None = None) -> dict[str, int]:
    """Split code (TRAIN or VAL) of every distinct group (see the module docstring)."""
    names = sorted(set(groups))
    if val_only:
        return dict.fromkeys(names, VAL)
    if val_list is not None:
        chosen = set(val_list)
        return {g: VAL if g in chosen else TRAIN for g in names}
    return {g: VAL if group_u(g, split_seed) < val_frac else TRAIN for g in names}


def stratified_val(robot_of_group: Mapping[str, str], split_seed: int,
                   val_frac: float) -> list[str]:
    """Val groups of a stratified list: per robot, the first of its groups in hash order."""
    by_robot: dict[str, list[str]] = {}
    for g, r in robot_of_group.items():
        by_robot.setdefault(r, []).append(g)
    val: list[str] = []
    for robot in sorted(by_robot):
        order = sorted(by_robot[robot], key=lambda g: (group_u(g, split_seed), g))
        n = len(order)
        if n == 1:
            k = int(group_u(order[0], split_seed) < val_frac)
        else:
            k = min(max(1, round(val_frac * n)), n - 1) if val_frac > 0 else 0
        val += order[:k]
    return sorted(val)


def split_fingerprint(val_groups: Iterable[str]) -> str:
    return hashlib.sha256("\n".join(sorted(set(val_groups))).encode()).hexdigest()[:16]


def read_val_list(path: str | Path, known: Iterable[str], split_by: str = "bag") -> list[str]:
    """The groups of a val list file (``#`` comments, one group a line); unknown names fail."""
    path = Path(path)
    if not path.is_file():
        raise GemNavDataError(f"{path}: val list not found; write one with `gemnav-data split`")
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise GemNavDataError(f"{path}: unreadable val list ({exc})") from exc
    names = [ln.split("#", 1)[0].strip() for ln in lines]
    names = [n for n in names if n]
    unknown = sorted(set(names) - set(known))
    if unknown:
        raise GemNavDataError(
            f"{path}: split group(s) {unknown[:5]} not in the frame store under split_by "
            f"{split_by} ({len(unknown)} unknown); fix the list or rebuild it with "
            f"`gemnav-data split --split-by {split_by}`")
    return sorted(set(names))


def split_warnings(split_of: Mapping[str, int], robot_of_group: Mapping[str, str],
                   val_only: bool) -> list[str]:
    """What is wrong with a split a lab should fix (empty split, robot absent from val)."""
    if val_only or not split_of:
        return []
    out = []
    for code, name in ((VAL, "val"), (TRAIN, "train")):
        if not any(c == code for c in split_of.values()):
            out.append(f"the {name} split is empty")
    robots: dict[str, list[int]] = {}
    for g, c in split_of.items():
        robots.setdefault(robot_of_group.get(g, ""), []).append(c)
    for r, codes in sorted(robots.items()):
        if len(codes) >= 2 and VAL not in codes and any(c == VAL for c in split_of.values()):
            out.append(f"robot {r!r} ({len(codes)} bags) has no bag in val")
    return out


def _largest_remainder(total: int, weights: NDArray[np.int64]) -> NDArray[np.int64]:
    """Integer shares of ``total`` proportional to ``weights`` (sum of weights >= total)."""
    w = weights.astype(np.float64)
    exact = total * w / w.sum()
    base = np.floor(exact).astype(np.int64)
    left = total - int(base.sum())
    order = np.lexsort((np.arange(len(w)), -(exact - base)))
    base[order[:left]] += 1
    return base


def water_fill(counts: Mapping[K, int], size: int) -> dict[K, int]:
    """Equal shares of ``size`` among keys with items, water-filled (see module docstring)."""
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


def modality_quotas(counts: dict[int, int], size: int) -> dict[int, int]:
    return water_fill(counts, size)


def eval_cell_quotas(modality: NDArray[np.integer], robot: NDArray[np.integer],
                     target: NDArray[np.integer], size: int) -> dict[tuple[int, int, int], int]:
    """Samples per (modality, robot, target) in an eval subset drawn from these samples."""
    counts = {int(m): int((modality == m).sum()) for m in np.unique(modality)}
    out: dict[tuple[int, int, int], int] = {}
    for m, q in water_fill(counts, size).items():
        in_m = modality == m
        per_robot = {int(r): int((in_m & (robot == r)).sum()) for r in np.unique(robot[in_m])}
        for r, qr in water_fill(per_robot, q).items():
            cell = in_m & (robot == r)
            targets = np.unique(target[cell])
            cell_n = np.array([(cell & (target == k)).sum() for k in targets], np.int64)
            for k, n in zip(targets, _largest_remainder(qr, cell_n), strict=True):
                out[(m, r, int(k))] = int(n)
    return out


def eval_subset(pair: NDArray[np.integer], modality: NDArray[np.integer],
                robot: NDArray[np.integer], target: NDArray[np.integer],
                is_val: NDArray[np.bool_], size: int,
                rng: np.random.Generator) -> NDArray[np.bool_]:
    """Mask of the eval-subset rows. ``pair`` numbers the samples (a row and its flip twin share
    one number, and then their modality, robot and target); at most one row per sample."""
    chosen = np.zeros(pair.size, dtype=bool)
    val = np.flatnonzero(is_val)
    if not val.size:
        return chosen
    _, first, inverse = np.unique(pair[val], return_index=True, return_inverse=True)
    rep = val[first]                                  # one row per sample
    quotas = eval_cell_quotas(modality[rep], robot[rep], target[rep], size)
    picked = []
    for (m, r, k), q in sorted(quotas.items()):
        cell = np.flatnonzero((modality[rep] == m) & (robot[rep] == r) & (target[rep] == k))
        picked.append(cell[rng.permutation(cell.size)[:q]])
    samples = np.sort(np.concatenate(picked)) if picked else np.zeros(0, np.int64)
    # Which row of each picked sample: uniform over its rows (original or twin).
    rows_of = np.argsort(inverse, kind="stable")
    n_rows = np.bincount(inverse, minlength=first.size)
    start = np.concatenate([[0], np.cumsum(n_rows)[:-1]])
    which = np.floor(rng.random(samples.size) * n_rows[samples]).astype(np.int64)
    chosen[val[rows_of[start[samples] + which]]] = True
    return chosen
