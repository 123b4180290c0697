"""Group-disjoint splits and the eval subset."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gemnav_data import splits
from gemnav_data.errors import GemNavDataError

FAST = settings(max_examples=30, deadline=None, derandomize=True)


def independent_val(group: str, split_seed: int, frac: float) -> bool:
    """The hash rule written out again (sha256 of "seed:group", first 8 bytes / 2**64)."""
    h = hashlib.sha256(f"{split_seed}:{group}".encode()).hexdigest()
    return int(h[:16], 16) / 18446744073709551616.0 < frac


@FAST
@given(
    n=st.integers(1, 60),
    frac=st.floats(0.0, 1.0),
    seed=st.integers(0, 100),
    perm_seed=st.integers(0, 100),
)
def test_split_depends_on_names_and_split_seed_only(
    n: int, frac: float, seed: int, perm_seed: int
) -> None:
    groups = [f"bag_{i}" for i in range(n)]
    a = splits.assign_groups(groups, seed, frac, False)
    assert a == {g: splits.VAL if independent_val(g, seed, frac) else splits.TRAIN
                 for g in groups}
    shuffled = list(np.random.default_rng(perm_seed).permutation(groups)) * 2  # order, repeats
    assert splits.assign_groups([str(g) for g in shuffled], seed, frac, False) == a


@FAST
@given(n=st.integers(2, 150), seed=st.integers(0, 100), pick=st.integers(0, 10_000))
def test_adding_or_removing_a_bag_moves_no_other(n: int, seed: int, pick: int) -> None:
    groups = [f"bag_{i:03d}" for i in range(n)]
    a = splits.assign_groups(groups, seed, 0.1, False)
    removed = groups[pick % n]
    b = splits.assign_groups([g for g in groups if g != removed], seed, 0.1, False)
    c = splits.assign_groups([*groups, f"new_{pick}"], seed, 0.1, False)
    assert all(b[g] == a[g] for g in b)
    assert all(c[g] == a[g] for g in a)


def test_two_stores_with_overlapping_bags_agree() -> None:
    one = [f"bag_{i}" for i in range(0, 80)]
    two = [f"bag_{i}" for i in range(40, 124)]
    a, b = (splits.assign_groups(g, 3, 0.1, False) for g in (one, two))
    assert all(a[g] == b[g] for g in set(one) & set(two))


def test_val_only_and_val_list() -> None:
    assert set(splits.assign_groups(["a", "b", "c"], 0, 0.1, True).values()) == {splits.VAL}
    got = splits.assign_groups(["a", "b", "c"], 0, 0.9, False, val_list=["b"])
    assert got == {"a": splits.TRAIN, "b": splits.VAL, "c": splits.TRAIN}


@FAST
@given(n_spot=st.integers(1, 40), n_jackal=st.integers(1, 12), seed=st.integers(0, 50),
       frac=st.floats(0.01, 0.5))
def test_stratified_list_puts_every_robot_in_both_splits(
    n_spot: int, n_jackal: int, seed: int, frac: float
) -> None:
    robot = {f"s{i}": "spot" for i in range(n_spot)} | {f"j{i}": "jackal" for i in range(n_jackal)}
    val = set(splits.stratified_val(robot, seed, frac))
    for r, n in (("spot", n_spot), ("jackal", n_jackal)):
        mine = {g for g, rr in robot.items() if rr == r}
        if n >= 2:
            assert 1 <= len(mine & val) <= n - 1
            assert len(mine & val) == min(max(1, round(frac * n)), n - 1)
        else:
            assert (mine <= val) == independent_val(next(iter(mine)), seed, frac)


def test_val_list_file_and_unknown_names(tmp_path: Path) -> None:
    f = tmp_path / "val.txt"
    f.write_text("# split_seed 0\nbag_b\n  bag_a  # a comment\n\n")
    assert splits.read_val_list(f, ["bag_a", "bag_b", "bag_c"]) == ["bag_a", "bag_b"]
    f.write_text("bag_a\nbag_zz\n")
    with pytest.raises(GemNavDataError, match="bag_zz"):
        splits.read_val_list(f, ["bag_a"])


def test_split_warnings_name_the_problem() -> None:
    robot = {"a": "spot", "b": "spot", "c": "jackal", "d": "jackal"}
    w = splits.split_warnings({"a": 1, "b": 0, "c": 0, "d": 0}, robot, False)
    assert w == ["robot 'jackal' (2 bags) has no bag in val"]
    assert splits.split_warnings({"a": 0, "b": 0}, robot, False) == ["the val split is empty"]
    assert splits.split_warnings({"a": 1, "b": 1}, robot, True) == []


def _rows(rng: np.random.Generator, n: int, weights: tuple[float, ...]) -> tuple[np.ndarray, ...]:
    modality = rng.choice([4, 5, 6], size=n, p=np.array(weights) / sum(weights))
    target = rng.choice([0, 1, 2], size=n, p=[0.8, 0.12, 0.08])
    target[modality == 4] = np.where(target[modality == 4] == 2, 0, target[modality == 4])
    return modality, target


@FAST
@given(
    seed=st.integers(0, 1000),
    n=st.integers(0, 3000),
    w=st.sampled_from([(1, 1, 1), (1, 0, 1), (0, 1, 0), (5, 1, 1), (1, 1, 0.02)]),
    flip=st.booleans(),
)
def test_eval_subset_is_balanced_one_row_per_sample_and_keeps_stop_rows(
    seed: int, n: int, w: tuple[float, ...], flip: bool
) -> None:
    rng = np.random.default_rng(seed)
    modality, target = _rows(rng, n, w)
    robot = (rng.random(n) < 0.3).astype(np.int64)        # two robots, 30 / 70
    is_val = rng.random(n) < 0.7
    pair = np.arange(n)
    if flip:  # every sample twice, as the build writes flip twins
        pair, modality, target, robot, is_val = (np.repeat(a, 2) for a in
                                                 (pair, modality, target, robot, is_val))
    chosen = splits.eval_subset(pair, modality, robot, target, is_val, 500,
                                np.random.default_rng(seed))
    assert not (chosen & ~is_val).any()
    assert np.bincount(pair[chosen]).max(initial=0) <= 1          # never both twins
    n_samples = np.unique(pair[is_val]).size
    assert chosen.sum() == min(500, n_samples)
    first = np.unique(pair, return_index=True)[1]
    samp = np.zeros(pair.size, bool)
    samp[first] = True
    counts = [int((chosen & (modality == m)).sum()) for m in (4, 5, 6)]
    avail = [int((is_val & samp & (modality == m)).sum()) for m in (4, 5, 6)]
    for c, a in zip(counts, avail, strict=True):
        # Balanced: a modality below the largest share is one that ran out of samples.
        assert c == a or c >= max(counts) - 1
    for m in (4, 5, 6):
        by_r = [int((chosen & (modality == m) & (robot == r)).sum()) for r in (0, 1)]
        av_r = [int((is_val & samp & (modality == m) & (robot == r)).sum()) for r in (0, 1)]
        for c, a in zip(by_r, av_r, strict=True):
            assert c == a or c >= max(by_r) - 1
        sel = chosen & (modality == m)
        pool = is_val & samp & (modality == m)
        if sel.sum() >= 40:
            stop_share = (target[pool] == 1).mean()
            assert abs((target[sel] == 1).mean() - stop_share) <= 2 / sel.sum() + 0.02
    again = splits.eval_subset(pair, modality, robot, target, is_val, 500,
                               np.random.default_rng(seed))
    assert np.array_equal(chosen, again)


def test_modality_quotas_water_fill() -> None:
    assert splits.modality_quotas({4: 1000, 5: 1000, 6: 1000}, 500) == {4: 166, 5: 167, 6: 167}
    assert splits.modality_quotas({4: 10, 5: 1000, 6: 1000}, 500) == {4: 10, 5: 245, 6: 245}
    assert splits.modality_quotas({4: 10, 5: 20, 6: 0}, 500) == {4: 10, 5: 20}
