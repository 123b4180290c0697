"""Group-disjoint splits and the eval subset."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from gemnav_data import splits

FAST = settings(max_examples=30, deadline=None, derandomize=True)


@FAST
@given(
    n=st.integers(1, 60),
    frac=st.floats(0.0, 1.0),
    seed=st.integers(0, 100),
    perm_seed=st.integers(0, 100),
)
def test_split_depends_on_names_and_seed_only(
    n: int, frac: float, seed: int, perm_seed: int
) -> None:
    groups = [f"bag_{i}" for i in range(n)]
    a = splits.assign_groups(groups, seed, frac, False)
    shuffled = list(np.random.default_rng(perm_seed).permutation(groups)) * 2  # order, repeats
    assert splits.assign_groups([str(g) for g in shuffled], seed, frac, False) == a
    n_val = sum(v == splits.VAL for v in a.values())
    assert n_val == splits.n_val_groups(n, frac)
    if n >= 2 and 0 < frac < 1:
        assert 1 <= n_val <= n - 1
    if frac == 0:
        assert n_val == 0


def test_val_fraction_rule_and_val_only() -> None:
    assert splits.n_val_groups(124, 0.1) == 12
    assert splits.n_val_groups(5, 0.1) == 1  # at least one val group
    assert splits.n_val_groups(1, 0.1) == 0  # a single group stays in train
    assert splits.n_val_groups(3, 1.0) == 3
    assert set(splits.assign_groups(["a", "b", "c"], 0, 0.1, True).values()) == {splits.VAL}


def test_other_seed_other_split() -> None:
    groups = [f"g{i}" for i in range(40)]
    seen = {
        tuple(
            sorted(
                g
                for g, s in splits.assign_groups(groups, seed, 0.1, False).items()
                if s == splits.VAL
            )
        )
        for seed in range(5)
    }
    assert len(seen) == 5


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
)
def test_eval_subset_is_balanced_and_keeps_stop_rows(
    seed: int, n: int, w: tuple[float, ...]
) -> None:
    rng = np.random.default_rng(seed)
    modality, target = _rows(rng, n, w)
    is_val = rng.random(n) < 0.7
    chosen = splits.eval_subset(modality, target, is_val, 500, np.random.default_rng(seed))
    assert not (chosen & ~is_val).any()
    assert chosen.sum() == min(500, is_val.sum())
    counts = [int((chosen & (modality == m)).sum()) for m in (4, 5, 6)]
    avail = [int((is_val & (modality == m)).sum()) for m in (4, 5, 6)]
    for c, a in zip(counts, avail, strict=True):
        # Balanced: a modality below the largest share is one that ran out of rows.
        assert c == a or c >= max(counts) - 1
    for m in (4, 5, 6):
        sel = chosen & (modality == m)
        pool = is_val & (modality == m)
        if sel.sum() >= 20:
            stop_share = (target[pool] == 1).mean()
            assert abs((target[sel] == 1).mean() - stop_share) <= 1 / sel.sum() + 1e-9
    again = splits.eval_subset(modality, target, is_val, 500, np.random.default_rng(seed))
    assert np.array_equal(chosen, again)


def test_modality_quotas_water_fill() -> None:
    assert splits.modality_quotas({4: 1000, 5: 1000, 6: 1000}, 500) == {4: 166, 5: 167, 6: 167}
    assert splits.modality_quotas({4: 10, 5: 1000, 6: 1000}, 500) == {4: 10, 5: 245, 6: 245}
    assert splits.modality_quotas({4: 10, 5: 20, 6: 0}, 500) == {4: 10, 5: 20}
